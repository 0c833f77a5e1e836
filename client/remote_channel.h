#pragma once
/// The gRPC side every remote command shares: one channel to vlma-server (plain or TLS,
/// the API token on every call), failure reports and output helpers. Internal to the vlma
/// binary (client/remote.cpp, client/access_commands.cpp). Thread-compatible.

#include <grpcpp/grpcpp.h>

#include <memory>
#include <string>

#include "client/format.h"
#include "client/remote_args.h"
#include "vlma/v1/vlma.grpc.pb.h"

namespace google::protobuf {
class Message;
class Timestamp;
}  // namespace google::protobuf

namespace vlma::cli {

using Stub = v1::AlignmentService::Stub;
template <class Req, class Resp>
using Method = grpc::Status (Stub::*)(grpc::ClientContext*, const Req&, Resp*);

constexpr int kExitOk = 0;
constexpr int kExitUsage = 2;
constexpr int kExitNoOverlap = 3;
constexpr int kExitServer = 4;

/// "PERMISSION_DENIED" for its code.
const char* CodeName(grpc::StatusCode c);
/// The exit code of a failed call: 2 for requests the server rejected as invalid, else 4.
int ExitCodeFor(grpc::StatusCode c);
/// Prints "vlma: <message>" (control characters escaped) on stderr; returns `code`.
int Fail(const std::string& message, int code);

/// One channel to the server (RemoteOptions: address, TLS roots, token) and the calls over it.
class Remote {
 public:
  explicit Remote(RemoteOptions opts);
  Stub& stub() { return *stub_; }
  const RemoteOptions& opts() const { return opts_; }

  /// Adds the API token (authorization: Bearer) to a context; every call goes through it.
  void Authorize(grpc::ClientContext& ctx) const;

  /// A unary call with the token and a deadline of `timeout_s` (<= 0: --timeout).
  template <class Req, class Resp>
  grpc::Status Call(Method<Req, Resp> method, const Req& req, Resp* resp, double timeout_s = 0) {
    grpc::ClientContext ctx;
    Authorize(ctx);
    const double t = timeout_s > 0 ? timeout_s : opts_.timeout_s;
    ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::milliseconds(static_cast<long long>(t * 1000)));
    return (stub_.get()->*method)(&ctx, req, resp);
  }

  /// Why `rpc` failed, for a person: unreachable server, missed deadline, or code and message
  /// (with a hint for UNAUTHENTICATED).
  std::string Describe(const std::string& rpc, const grpc::Status& s);
  /// Prints why `rpc` failed; returns the exit code for it.
  int Report(const std::string& rpc, const grpc::Status& s) { return Fail(Describe(rpc, s), ExitCodeFor(s.error_code())); }

 private:
  RemoteOptions opts_;
  std::shared_ptr<grpc::Channel> channel_;
  std::unique_ptr<Stub> stub_;
};

/// All pages of a List* call merged into one response (next_page_token cleared).
template <class Req, class Resp>
grpc::Status ListAll(Remote& r, Method<Req, Resp> method, Req req, Resp* all) {
  for (int page = 0; page < 100000; ++page) {
    Resp resp;
    grpc::Status s = r.Call(method, req, &resp);
    if (!s.ok()) return s;
    all->MergeFrom(resp);
    if (resp.next_page_token().empty() || resp.next_page_token() == req.page_token()) break;
    req.set_page_token(resp.next_page_token());
  }
  all->clear_next_page_token();
  return grpc::Status::OK;
}

/// The message as protobuf JSON on stdout (one line).
int PrintJson(const google::protobuf::Message& m);
/// The table, or `empty_message` when it has no rows.
int PrintTable(const Table& t, const std::string& empty_message);
/// FormatUtc of a Timestamp.
std::string Ts(const google::protobuf::Timestamp& t);

}  // namespace vlma::cli
