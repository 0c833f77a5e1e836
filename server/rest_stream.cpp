// REST gateway, gRPC half: generic calls through the in-process channel, unary and
// server-streaming (a streamed reply is read one message per poll).
#include <google/protobuf/message.h>
#include <grpcpp/client_context.h>
#include <grpcpp/completion_queue.h>
#include <grpcpp/generic/generic_stub.h>
#include <grpcpp/support/byte_buffer.h>

#include <algorithm>
#include <optional>

#include "server/rest_gateway.h"
#include "server/rest_internal.h"
#include "server/status_map.h"

namespace vlma::server {

namespace pb = google::protobuf;
using Clock = std::chrono::steady_clock;

namespace rest_internal {

grpc::ByteBuffer ToByteBuffer(const pb::Message& message) {
  std::string bytes;
  message.SerializeToString(&bytes);
  grpc::Slice slice(bytes);
  return grpc::ByteBuffer(&slice, 1);
}

bool FromByteBuffer(const grpc::ByteBuffer& buffer, pb::Message* message) {
  std::vector<grpc::Slice> slices;
  if (!buffer.Dump(&slices).ok()) return false;
  std::string bytes;
  bytes.reserve(buffer.Length());
  for (const grpc::Slice& s : slices) {
    bytes.append(reinterpret_cast<const char*>(s.begin()), s.size());
  }
  return message->ParseFromString(bytes);
}

namespace {

bool ValidMetadata(const std::string& key, const std::string& value) {
  if (key.empty() || key.rfind("grpc-", 0) == 0 || key == kGatewayMetadataKey) return false;
  for (char c : key) {
    const bool ok =
        (c >= 'a' && c <= 'z') || (c >= '0' && c <= '9') || c == '-' || c == '_' || c == '.';
    if (!ok) return false;
  }
  return std::all_of(value.begin(), value.end(), [](char c) { return c >= 0x20 && c < 0x7F; });
}

}  // namespace

void PrepareContext(grpc::ClientContext* ctx, const HttpRequest& http) {
  ctx->AddMetadata(kGatewayMetadataKey, "rest");
  for (const auto& [key, value] : http.metadata) {
    if (ValidMetadata(key, value)) ctx->AddMetadata(key, value);
  }
}

namespace {

// ---- Streaming reply -----------------------------------------------------------------------

/// A server-streaming generic call driven through its own completion queue. At most one
/// operation is outstanding at a time, so every event is the one being waited for.
class GrpcResponseStream final : public ResponseStream {
 public:
  GrpcResponseStream(std::shared_ptr<grpc::Channel> channel, std::string method, ReplySpec spec,
                     RpcMetrics metrics)
      : stub_(std::move(channel)),
        method_(std::move(method)),
        spec_(std::move(spec)),
        metrics_(metrics),
        start_(Clock::now()) {}

  ~GrpcResponseStream() override {
    if (call_ != nullptr && !finished_) {
      ctx_.TryCancel();
      if (read_pending_) WaitForever();
      FinishCall();
    }
    cq_.Shutdown();
    void* tag = nullptr;
    bool ok = false;
    while (cq_.Next(&tag, &ok)) {
    }
  }

  /// Starts the call and waits for the first message or the end of the stream. Returns
  /// the call's error when it ended with one before any message.
  grpc::Status Start(const pb::Message& request, const HttpRequest& http) {
    PrepareContext(&ctx_, http);
    call_ = stub_.PrepareCall(&ctx_, method_, &cq_);
    if (call_ == nullptr) return {grpc::StatusCode::INTERNAL, "cannot prepare " + method_};
    call_->StartCall(this);
    bool ok = WaitForever();
    if (ok) {
      call_->WriteLast(ToByteBuffer(request), grpc::WriteOptions(), this);
      ok = WaitForever();
    }
    if (ok) {
      call_->Read(&buffer_, this);
      ok = WaitForever();
    }
    if (ok) {
      first_ = Convert();
      return grpc::Status::OK;
    }
    FinishCall();
    ended_ = true;
    return status_;
  }

  Poll Next(std::string* chunk, std::chrono::milliseconds wait) override {
    if (first_) {
      *chunk = std::move(*first_);
      first_.reset();
      return Poll::kChunk;
    }
    if (ended_) return Poll::kEnd;
    if (!read_pending_) {
      call_->Read(&buffer_, this);
      read_pending_ = true;
    }
    bool ok = false;
    if (!Wait(std::chrono::system_clock::now() + wait, &ok)) return Poll::kWaiting;
    read_pending_ = false;
    if (ok) {
      *chunk = Convert();
      return Poll::kChunk;
    }
    FinishCall();
    ended_ = true;
    if (status_.ok() || convert_failed_) return Poll::kEnd;  // (that error line went out)
    *chunk = "{\"error\":" + JsonErrorBody(status_.error_code(), status_.error_message()) + "}";
    return Poll::kChunk;
  }

  void Cancel() override { ctx_.TryCancel(); }

 private:
  /// JSON of the message in buffer_; on failure an error line, and the call is cancelled.
  std::string Convert() {
    Result<std::string> json = ReplyToJson(spec_, buffer_);
    if (json.ok()) return *json;
    convert_failed_ = true;
    ctx_.TryCancel();
    return "{\"error\":" + JsonErrorBody(grpc::StatusCode::INTERNAL, json.status().message()) + "}";
  }

  /// False on timeout; else *ok is the event's success flag.
  bool Wait(std::chrono::system_clock::time_point deadline, bool* ok) {
    void* tag = nullptr;
    return cq_.AsyncNext(&tag, ok, deadline) == grpc::CompletionQueue::GOT_EVENT;
  }

  bool WaitForever() {
    void* tag = nullptr;
    bool ok = false;
    return cq_.Next(&tag, &ok) && ok;
  }

  void FinishCall() {
    call_->Finish(&status_, this);
    WaitForever();
    finished_ = true;
    const double seconds = std::chrono::duration<double>(Clock::now() - start_).count();
    metrics_.Record("rest", method_, GrpcCodeName(status_.error_code()), seconds);
  }

  grpc::ClientContext ctx_;
  grpc::CompletionQueue cq_;
  grpc::GenericStub stub_;
  std::string method_;
  ReplySpec spec_;
  RpcMetrics metrics_;
  Clock::time_point start_;
  std::unique_ptr<grpc::GenericClientAsyncReaderWriter> call_;
  grpc::ByteBuffer buffer_;
  grpc::Status status_;
  std::optional<std::string> first_;
  bool read_pending_ = false;
  bool convert_failed_ = false;
  bool finished_ = false;
  bool ended_ = false;
};

}  // namespace

std::shared_ptr<ResponseStream> StartResponseStream(std::shared_ptr<grpc::Channel> channel,
                                                    const std::string& method,
                                                    const ReplySpec& spec, RpcMetrics metrics,
                                                    const pb::Message& request,
                                                    const HttpRequest& http, grpc::Status* status) {
  auto stream = std::make_shared<GrpcResponseStream>(std::move(channel), method, spec, metrics);
  *status = stream->Start(request, http);
  if (!status->ok()) return nullptr;
  return stream;
}

}  // namespace rest_internal

grpc::Status GenericUnaryCall(const std::shared_ptr<grpc::Channel>& channel,
                              grpc::ClientContext* ctx, const std::string& method,
                              const grpc::ByteBuffer& request, grpc::ByteBuffer* reply) {
  grpc::CompletionQueue cq;
  grpc::GenericStub stub(channel);
  grpc::Status status;
  {
    auto call = stub.PrepareUnaryCall(ctx, method, request, &cq);
    call->StartCall();
    call->Finish(reply, &status, reply);
    void* tag = nullptr;
    bool ok = false;
    cq.Next(&tag, &ok);
  }
  cq.Shutdown();
  void* tag = nullptr;
  bool ok = false;
  while (cq.Next(&tag, &ok)) {
  }
  return status;
}

}  // namespace vlma::server
