#include "client/remote_channel.h"

#include <google/protobuf/util/json_util.h>

#include <iostream>

namespace vlma::cli {
namespace {

std::shared_ptr<grpc::ChannelCredentials> Credentials(const RemoteOptions& o) {
  if (o.tls_ca_pem.empty()) return grpc::InsecureChannelCredentials();
  grpc::SslCredentialsOptions ssl;
  ssl.pem_root_certs = o.tls_ca_pem;
  ssl.pem_cert_chain = o.tls_cert_pem;
  ssl.pem_private_key = o.tls_key_pem;
  return grpc::SslCredentials(ssl);
}

}  // namespace

const char* CodeName(grpc::StatusCode c) {
  static const char* kNames[] = {"OK", "CANCELLED", "UNKNOWN", "INVALID_ARGUMENT", "DEADLINE_EXCEEDED",
                                 "NOT_FOUND", "ALREADY_EXISTS", "PERMISSION_DENIED", "RESOURCE_EXHAUSTED",
                                 "FAILED_PRECONDITION", "ABORTED", "OUT_OF_RANGE", "UNIMPLEMENTED", "INTERNAL",
                                 "UNAVAILABLE", "DATA_LOSS", "UNAUTHENTICATED"};
  const int i = static_cast<int>(c);
  return i >= 0 && i < 17 ? kNames[i] : "UNKNOWN";
}

int ExitCodeFor(grpc::StatusCode c) {
  switch (c) {
    case grpc::StatusCode::OK: return kExitOk;
    case grpc::StatusCode::INVALID_ARGUMENT:
    case grpc::StatusCode::NOT_FOUND:
    case grpc::StatusCode::ALREADY_EXISTS:
    case grpc::StatusCode::FAILED_PRECONDITION:
    case grpc::StatusCode::OUT_OF_RANGE: return kExitUsage;
    default: return kExitServer;
  }
}

int Fail(const std::string& message, int code) {
  std::cerr << "vlma: " << Printable(message) << "\n";
  return code;
}

Remote::Remote(RemoteOptions opts) : opts_(std::move(opts)) {
  grpc::ChannelArguments args;
  args.SetMaxReceiveMessageSize(-1);  // trajectories and alignments can exceed 4 MB
  // Reconnect soon after the server comes back (gRPC's default backoff grows to 120 s),
  // so the retries of an upload find it.
  args.SetInt(GRPC_ARG_INITIAL_RECONNECT_BACKOFF_MS, 500);
  args.SetInt(GRPC_ARG_MIN_RECONNECT_BACKOFF_MS, 500);
  args.SetInt(GRPC_ARG_MAX_RECONNECT_BACKOFF_MS, 4000);
  if (!opts_.tls_server_name.empty()) args.SetSslTargetNameOverride(opts_.tls_server_name);
  channel_ = grpc::CreateCustomChannel(opts_.server, Credentials(opts_), args);
  stub_ = v1::AlignmentService::NewStub(channel_);
}

void Remote::Authorize(grpc::ClientContext& ctx) const {
  if (!opts_.token.empty()) ctx.AddMetadata("authorization", "Bearer " + opts_.token);
}

std::string Remote::Describe(const std::string& rpc, const grpc::Status& s) {
  const bool connected = channel_->GetState(false) == GRPC_CHANNEL_READY;
  if (s.error_code() == grpc::StatusCode::UNAVAILABLE ||
      (s.error_code() == grpc::StatusCode::DEADLINE_EXCEEDED && !connected)) {
    std::string why = "cannot reach vlma-server at " + opts_.server + ": " + s.error_message();
    if (opts_.tls_ca_pem.empty()) why += " (if it serves TLS: --tls-ca FILE or $VLMA_TLS_CA)";
    return why;
  }
  if (s.error_code() == grpc::StatusCode::DEADLINE_EXCEEDED) {
    return "vlma-server at " + opts_.server + " did not answer " + rpc + " in time (" + s.error_message() + ")";
  }
  std::string why = rpc + ": " + CodeName(s.error_code()) + ": " + s.error_message();
  if (s.error_code() == grpc::StatusCode::UNAUTHENTICATED && opts_.token.empty()) {
    why += " (give a token: --token-file FILE or $VLMA_TOKEN; an admin makes one with vlma-server token create)";
  }
  return why;
}

int PrintJson(const google::protobuf::Message& m) {
  google::protobuf::util::JsonPrintOptions o;
  o.always_print_primitive_fields = true;
  std::string out;
  const auto st = google::protobuf::util::MessageToJsonString(m, &out, o);
  if (!st.ok()) return Fail("cannot print the response as JSON: " + st.ToString(), kExitServer);
  std::cout << out << "\n";
  return kExitOk;
}

int PrintTable(const Table& t, const std::string& empty_message) {
  std::cout << (t.rows() == 0 ? Printable(empty_message) + "\n" : t.ToString());
  return kExitOk;
}

std::string Ts(const google::protobuf::Timestamp& t) { return FormatUtc(t.seconds(), t.nanos()); }

}  // namespace vlma::cli
