#include "server/rest_gateway.h"

#include <google/api/annotations.pb.h>
#include <google/protobuf/descriptor.h>
#include <google/protobuf/message.h>
#include <google/protobuf/util/json_util.h>
#include <grpcpp/client_context.h>
#include <grpcpp/completion_queue.h>
#include <grpcpp/generic/generic_stub.h>
#include <grpcpp/support/byte_buffer.h>

#include <algorithm>
#include <charconv>
#include <cmath>
#include <cstdint>
#include <limits>
#include <optional>
#include <set>

#include "server/status_map.h"

namespace vlma::server {

namespace pb = google::protobuf;
using Clock = std::chrono::steady_clock;

namespace {

// ---- Small text helpers --------------------------------------------------------------------

std::vector<std::string> Split(std::string_view s, char sep) {
  std::vector<std::string> out;
  size_t pos = 0;
  for (;;) {
    const size_t next = s.find(sep, pos);
    out.emplace_back(s.substr(pos, next == std::string_view::npos ? s.npos : next - pos));
    if (next == std::string_view::npos) return out;
    pos = next + 1;
  }
}

bool IsBlank(std::string_view s) {
  return std::all_of(s.begin(), s.end(),
                     [](char c) { return c == ' ' || c == '\t' || c == '\r' || c == '\n'; });
}

int HexValue(char c) {
  if (c >= '0' && c <= '9') return c - '0';
  if (c >= 'a' && c <= 'f') return c - 'a' + 10;
  if (c >= 'A' && c <= 'F') return c - 'A' + 10;
  return -1;
}

int Base64Value(char c) {
  if (c >= 'A' && c <= 'Z') return c - 'A';
  if (c >= 'a' && c <= 'z') return c - 'a' + 26;
  if (c >= '0' && c <= '9') return c - '0' + 52;
  if (c == '+' || c == '-') return 62;
  if (c == '/' || c == '_') return 63;
  return -1;
}

/// Standard or URL-safe alphabet, padding optional.
Result<std::string> Base64Decode(std::string_view in) {
  while (!in.empty() && in.back() == '=') in.remove_suffix(1);
  if (in.size() % 4 == 1) return InvalidArgument("bad base64 length");
  std::string out;
  std::uint32_t acc = 0;
  int bits = 0;
  for (char c : in) {
    const int v = Base64Value(c);
    if (v < 0) return InvalidArgument(std::string("bad base64 character '") + c + "'");
    acc = (acc << 6) | static_cast<std::uint32_t>(v);
    bits += 6;
    if (bits >= 8) {
      bits -= 8;
      out += static_cast<char>((acc >> bits) & 0xFF);
    }
  }
  return out;
}

// ---- Path template parsing -----------------------------------------------------------------

bool ValidFieldPath(std::string_view path) {
  if (path.empty()) return false;
  for (const std::string& part : Split(path, '.')) {
    if (part.empty() || (part[0] >= '0' && part[0] <= '9')) return false;
    for (char c : part) {
      const bool ok =
          (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') || c == '_';
      if (!ok) return false;
    }
  }
  return true;
}

Result<PathTemplate::Segment> ParseSegment(std::string_view token) {
  using Kind = PathTemplate::Segment::Kind;
  if (token.empty()) return InvalidArgument("empty path segment");
  if (token == "*") return PathTemplate::Segment{Kind::kWildcard, {}};
  if (token == "**") return PathTemplate::Segment{Kind::kDeepWildcard, {}};
  if (token.find_first_of("{}*=") != std::string_view::npos) {
    return InvalidArgument("bad path segment '" + std::string(token) + "'");
  }
  return PathTemplate::Segment{Kind::kLiteral, std::string(token)};
}

/// Appends the '/'-separated segments of `text` to *out.
Status ParseSegments(std::string_view text, std::vector<PathTemplate::Segment>* out) {
  for (const std::string& token : Split(text, '/')) {
    VLMA_ASSIGN_OR_RETURN(PathTemplate::Segment seg, ParseSegment(token));
    out->push_back(std::move(seg));
  }
  return Status::Ok();
}

/// Position of the ':' starting the custom verb (outside braces, after the last '/'), or
/// npos.
size_t VerbColon(std::string_view t) {
  int depth = 0;
  size_t colon = std::string_view::npos;
  for (size_t i = 0; i < t.size(); ++i) {
    if (t[i] == '{') ++depth;
    if (t[i] == '}') --depth;
    if (depth == 0 && t[i] == '/') colon = std::string_view::npos;
    if (depth == 0 && t[i] == ':') colon = i;
  }
  return colon;
}

Status ParseVariable(std::string_view inner, PathTemplate* out) {
  const size_t eq = inner.find('=');
  PathTemplate::Variable var;
  var.field_path = std::string(inner.substr(0, eq));
  if (!ValidFieldPath(var.field_path)) {
    return InvalidArgument("bad variable field path '" + var.field_path + "'");
  }
  var.begin = out->segments.size();
  VLMA_RETURN_IF_ERROR(
      ParseSegments(eq == std::string_view::npos ? "*" : inner.substr(eq + 1), &out->segments));
  var.end = out->segments.size();
  out->variables.push_back(std::move(var));
  return Status::Ok();
}

Status ParseTemplateInto(std::string_view t, PathTemplate* out) {
  if (t.empty() || t[0] != '/') return InvalidArgument("must start with '/'");
  const size_t colon = VerbColon(t);
  if (colon != std::string_view::npos) {
    out->verb = std::string(t.substr(colon + 1));
    if (out->verb.empty()) return InvalidArgument("empty custom verb");
    t = t.substr(0, colon);
  }
  size_t pos = 1;
  while (pos <= t.size()) {
    if (pos < t.size() && t[pos] == '{') {
      const size_t close = t.find('}', pos);
      if (close == std::string_view::npos) return InvalidArgument("unbalanced '{'");
      const std::string_view inner = t.substr(pos + 1, close - pos - 1);
      if (inner.find('{') != std::string_view::npos) return InvalidArgument("nested variable");
      VLMA_RETURN_IF_ERROR(ParseVariable(inner, out));
      pos = close + 1;
    } else {
      const size_t end = std::min(t.find('/', pos), t.size());
      VLMA_ASSIGN_OR_RETURN(PathTemplate::Segment seg, ParseSegment(t.substr(pos, end - pos)));
      out->segments.push_back(std::move(seg));
      pos = end;
    }
    if (pos == t.size()) break;
    if (t[pos] != '/') return InvalidArgument("expected '/' after a variable");
    ++pos;
    if (pos == t.size()) return InvalidArgument("trailing '/'");
  }
  for (size_t i = 0; i + 1 < out->segments.size(); ++i) {
    if (out->segments[i].kind == PathTemplate::Segment::Kind::kDeepWildcard) {
      return InvalidArgument("'**' must be the last segment");
    }
  }
  return Status::Ok();
}

// ---- Reflection helpers --------------------------------------------------------------------

const pb::FieldDescriptor* FindField(const pb::Descriptor* d, std::string_view name) {
  if (const pb::FieldDescriptor* f = d->FindFieldByName(std::string(name))) return f;
  for (int i = 0; i < d->field_count(); ++i) {
    if (d->field(i)->json_name() == name) return d->field(i);
  }
  return nullptr;
}

/// Walks `path` through singular message fields of `d`; returns the leaf field.
Result<const pb::FieldDescriptor*> ResolveFieldPath(const pb::Descriptor* d,
                                                    std::string_view path) {
  const std::vector<std::string> parts = Split(path, '.');
  const pb::FieldDescriptor* f = nullptr;
  for (size_t i = 0; i < parts.size(); ++i) {
    if (f != nullptr) {
      if (f->cpp_type() != pb::FieldDescriptor::CPPTYPE_MESSAGE || f->is_repeated()) {
        return InvalidArgument("field '" + f->name() + "' of " + d->full_name() +
                               " is not a singular message");
      }
      d = f->message_type();
    }
    f = FindField(d, parts[i]);
    if (f == nullptr) {
      return InvalidArgument("no field '" + parts[i] + "' in " + d->full_name());
    }
  }
  return f;
}

struct FieldRef {
  pb::Message* owner = nullptr;
  const pb::FieldDescriptor* field = nullptr;
  std::string canonical;  ///< proto names joined by '.'
};

/// Like ResolveFieldPath, creating the intermediate messages.
Result<FieldRef> ResolveMutable(pb::Message* message, std::string_view path) {
  FieldRef ref{message, nullptr, {}};
  const std::vector<std::string> parts = Split(path, '.');
  for (size_t i = 0; i < parts.size(); ++i) {
    const pb::Descriptor* d = ref.owner->GetDescriptor();
    const pb::FieldDescriptor* f = FindField(d, parts[i]);
    if (f == nullptr) return InvalidArgument("no field '" + parts[i] + "' in " + d->full_name());
    ref.canonical += (i > 0 ? "." : "") + f->name();
    if (i + 1 == parts.size()) {
      ref.field = f;
      break;
    }
    if (f->cpp_type() != pb::FieldDescriptor::CPPTYPE_MESSAGE || f->is_repeated()) {
      return InvalidArgument("field '" + ref.canonical + "' is not a singular message");
    }
    ref.owner = ref.owner->GetReflection()->MutableMessage(ref.owner, f);
  }
  return ref;
}

template <class T>
Result<T> ParseNumber(std::string_view v) {
  T out{};
  const char* end = v.data() + v.size();
  auto [p, ec] = std::from_chars(v.data(), end, out);
  if (v.empty() || ec != std::errc() || p != end) {
    return InvalidArgument("'" + std::string(v) + "' is not a valid number of this type");
  }
  return out;
}

Result<bool> ParseBool(std::string_view v) {
  if (v == "true" || v == "1") return true;
  if (v == "false" || v == "0") return false;
  return InvalidArgument("'" + std::string(v) + "' is not a bool (true/false/1/0)");
}

Result<int> ParseEnum(const pb::FieldDescriptor* f, std::string_view v) {
  if (const pb::EnumValueDescriptor* e = f->enum_type()->FindValueByName(std::string(v))) {
    return e->number();
  }
  Result<int> n = ParseNumber<int>(v);
  if (n.ok() && f->enum_type()->FindValueByNumber(*n) != nullptr) return n;
  return InvalidArgument("'" + std::string(v) + "' is not a value of " +
                         f->enum_type()->full_name());
}

/// Sets or appends one scalar value.
Status SetScalar(const FieldRef& ref, std::string_view v) {
  pb::Message* m = ref.owner;
  const pb::FieldDescriptor* f = ref.field;
  const pb::Reflection* r = m->GetReflection();
  const bool rep = f->is_repeated();
  switch (f->cpp_type()) {
    case pb::FieldDescriptor::CPPTYPE_INT32: {
      VLMA_ASSIGN_OR_RETURN(std::int32_t x, ParseNumber<std::int32_t>(v));
      rep ? r->AddInt32(m, f, x) : r->SetInt32(m, f, x);
      return Status::Ok();
    }
    case pb::FieldDescriptor::CPPTYPE_INT64: {
      VLMA_ASSIGN_OR_RETURN(std::int64_t x, ParseNumber<std::int64_t>(v));
      rep ? r->AddInt64(m, f, x) : r->SetInt64(m, f, x);
      return Status::Ok();
    }
    case pb::FieldDescriptor::CPPTYPE_UINT32: {
      VLMA_ASSIGN_OR_RETURN(std::uint32_t x, ParseNumber<std::uint32_t>(v));
      rep ? r->AddUInt32(m, f, x) : r->SetUInt32(m, f, x);
      return Status::Ok();
    }
    case pb::FieldDescriptor::CPPTYPE_UINT64: {
      VLMA_ASSIGN_OR_RETURN(std::uint64_t x, ParseNumber<std::uint64_t>(v));
      rep ? r->AddUInt64(m, f, x) : r->SetUInt64(m, f, x);
      return Status::Ok();
    }
    case pb::FieldDescriptor::CPPTYPE_DOUBLE: {
      VLMA_ASSIGN_OR_RETURN(double x, ParseNumber<double>(v));
      rep ? r->AddDouble(m, f, x) : r->SetDouble(m, f, x);
      return Status::Ok();
    }
    case pb::FieldDescriptor::CPPTYPE_FLOAT: {
      VLMA_ASSIGN_OR_RETURN(double x, ParseNumber<double>(v));
      if (std::isfinite(x) && std::fabs(x) > std::numeric_limits<float>::max()) {
        return InvalidArgument("'" + std::string(v) + "' is out of float range");
      }
      rep ? r->AddFloat(m, f, static_cast<float>(x)) : r->SetFloat(m, f, static_cast<float>(x));
      return Status::Ok();
    }
    case pb::FieldDescriptor::CPPTYPE_BOOL: {
      VLMA_ASSIGN_OR_RETURN(bool x, ParseBool(v));
      rep ? r->AddBool(m, f, x) : r->SetBool(m, f, x);
      return Status::Ok();
    }
    case pb::FieldDescriptor::CPPTYPE_ENUM: {
      VLMA_ASSIGN_OR_RETURN(int x, ParseEnum(f, v));
      rep ? r->AddEnumValue(m, f, x) : r->SetEnumValue(m, f, x);
      return Status::Ok();
    }
    case pb::FieldDescriptor::CPPTYPE_STRING: {
      std::string x(v);
      if (f->type() == pb::FieldDescriptor::TYPE_BYTES) {
        VLMA_ASSIGN_OR_RETURN(x, Base64Decode(v));
      }
      rep ? r->AddString(m, f, std::move(x)) : r->SetString(m, f, std::move(x));
      return Status::Ok();
    }
    case pb::FieldDescriptor::CPPTYPE_MESSAGE:
      break;
  }
  return InvalidArgument("is a message; set its fields ('" + ref.canonical + ".<field>')");
}

// ---- gRPC plumbing -------------------------------------------------------------------------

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

bool ValidMetadata(const std::string& key, const std::string& value) {
  if (key.empty() || key.rfind("grpc-", 0) == 0 || key == kGatewayMetadataKey) return false;
  for (char c : key) {
    const bool ok =
        (c >= 'a' && c <= 'z') || (c >= '0' && c <= '9') || c == '-' || c == '_' || c == '.';
    if (!ok) return false;
  }
  return std::all_of(value.begin(), value.end(), [](char c) { return c >= 0x20 && c < 0x7F; });
}

void PrepareContext(grpc::ClientContext* ctx, const HttpRequest& http) {
  ctx->AddMetadata(kGatewayMetadataKey, "rest");
  for (const auto& [key, value] : http.metadata) {
    if (ValidMetadata(key, value)) ctx->AddMetadata(key, value);
  }
}

HttpResponse ErrorResponse(grpc::StatusCode code, const std::string& message, int http_status = 0) {
  HttpResponse r;
  r.status = http_status != 0 ? http_status : HttpStatusFromGrpc(code);
  r.body = JsonErrorBody(code, message);
  return r;
}

/// How a route's replies are printed.
struct ReplySpec {
  const pb::Descriptor* output = nullptr;
  const pb::FieldDescriptor* response_body = nullptr;  ///< nullptr: the whole message
  pb::util::JsonPrintOptions print;
};

/// Parses a reply and prints it as one line of JSON.
Result<std::string> ReplyToJson(const ReplySpec& spec, const grpc::ByteBuffer& buffer) {
  const pb::Message* proto = pb::MessageFactory::generated_factory()->GetPrototype(spec.output);
  if (proto == nullptr) return Internal("no generated type for " + spec.output->full_name());
  std::unique_ptr<pb::Message> reply(proto->New());
  if (!FromByteBuffer(buffer, reply.get())) {
    return Internal("cannot parse the " + spec.output->full_name() + " reply");
  }
  const pb::Message* printed = reply.get();
  if (spec.response_body != nullptr) {
    printed = &reply->GetReflection()->GetMessage(*reply, spec.response_body);
  }
  std::string json;
  const auto st = pb::util::MessageToJsonString(*printed, &json, spec.print);
  if (!st.ok()) return Internal("cannot print the reply as JSON: " + std::string(st.message()));
  return json;
}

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

// ---- Public helpers ------------------------------------------------------------------------

size_t PathTemplate::literal_count() const {
  return static_cast<size_t>(std::count_if(segments.begin(), segments.end(), [](const Segment& s) {
    return s.kind == Segment::Kind::kLiteral;
  }));
}

Result<PathTemplate> ParsePathTemplate(std::string_view text) {
  PathTemplate t;
  Status st = ParseTemplateInto(text, &t);
  if (!st.ok()) return st.WithContext("path template '" + std::string(text) + "'");
  return t;
}

Result<std::string> PercentDecode(std::string_view text, bool plus_is_space) {
  std::string out;
  out.reserve(text.size());
  for (size_t i = 0; i < text.size(); ++i) {
    const char c = text[i];
    if (c == '%') {
      const int hi = i + 2 < text.size() ? HexValue(text[i + 1]) : -1;
      const int lo = i + 2 < text.size() ? HexValue(text[i + 2]) : -1;
      if (hi < 0 || lo < 0) {
        return InvalidArgument("bad percent-encoding in '" + std::string(text) + "'");
      }
      out += static_cast<char>(hi * 16 + lo);
      i += 2;
    } else {
      out += (plus_is_space && c == '+') ? ' ' : c;
    }
  }
  return out;
}

bool MatchPathTemplate(const PathTemplate& tmpl, const std::vector<std::string>& segments,
                       std::vector<std::pair<std::string, std::string>>* bindings) {
  using Kind = PathTemplate::Segment::Kind;
  const auto& ts = tmpl.segments;
  const bool deep = !ts.empty() && ts.back().kind == Kind::kDeepWildcard;
  const size_t fixed = deep ? ts.size() - 1 : ts.size();
  if (deep ? segments.size() < fixed : segments.size() != fixed) return false;
  std::vector<std::string> decoded(segments.size());
  for (size_t i = 0; i < segments.size(); ++i) {
    Result<std::string> d = PercentDecode(segments[i], false);
    if (!d.ok()) return false;
    decoded[i] = std::move(*d);
    if (i >= fixed) continue;
    if (decoded[i].empty()) return false;
    if (ts[i].kind == Kind::kLiteral && decoded[i] != ts[i].literal) return false;
  }
  bindings->clear();
  for (const PathTemplate::Variable& v : tmpl.variables) {
    const size_t end = (deep && v.end == ts.size()) ? segments.size() : v.end;
    std::string value;
    for (size_t i = v.begin; i < end; ++i) value += (i > v.begin ? "/" : "") + decoded[i];
    bindings->emplace_back(v.field_path, std::move(value));
  }
  return true;
}

Status SetFieldFromString(pb::Message* message, std::string_view field_path,
                          std::string_view value) {
  VLMA_ASSIGN_OR_RETURN(FieldRef ref, ResolveMutable(message, field_path));
  Status st = SetScalar(ref, value);
  if (!st.ok()) return st.WithContext("field '" + ref.canonical + "'");
  return Status::Ok();
}

Status GatewayOptions::Validate() const { return Status::Ok(); }

// ---- Gateway -------------------------------------------------------------------------------

struct RestGateway::Route {
  RouteInfo info;
  PathTemplate tmpl;
  const pb::MethodDescriptor* method = nullptr;
  const pb::FieldDescriptor* body_field = nullptr;  ///< for body: "<field>"
  ReplySpec reply;
};

struct RestGateway::Match {
  const Route* route = nullptr;
  std::vector<std::pair<std::string, std::string>> bindings;
};

namespace {

Status RulePattern(const google::api::HttpRule& rule, std::string* verb, std::string* path) {
  using R = google::api::HttpRule;
  switch (rule.pattern_case()) {
    case R::kGet:
      *verb = "GET";
      *path = rule.get();
      return Status::Ok();
    case R::kPut:
      *verb = "PUT";
      *path = rule.put();
      return Status::Ok();
    case R::kPost:
      *verb = "POST";
      *path = rule.post();
      return Status::Ok();
    case R::kDelete:
      *verb = "DELETE";
      *path = rule.delete_();
      return Status::Ok();
    case R::kPatch:
      *verb = "PATCH";
      *path = rule.patch();
      return Status::Ok();
    case R::kCustom:
      *verb = rule.custom().kind();
      *path = rule.custom().path();
      return Status::Ok();
    case R::PATTERN_NOT_SET:
      break;
  }
  return InvalidArgument("rule has no HTTP method");
}

Status CheckPathFields(const pb::Descriptor* input, const PathTemplate& tmpl) {
  for (const PathTemplate::Variable& v : tmpl.variables) {
    VLMA_ASSIGN_OR_RETURN(const pb::FieldDescriptor* f, ResolveFieldPath(input, v.field_path));
    if (f->is_repeated() || f->cpp_type() == pb::FieldDescriptor::CPPTYPE_MESSAGE) {
      return InvalidArgument("path variable '" + v.field_path + "' is not a singular scalar");
    }
  }
  return Status::Ok();
}

Result<const pb::FieldDescriptor*> MessageField(const pb::Descriptor* d, const std::string& name,
                                                const char* what) {
  const pb::FieldDescriptor* f = d->FindFieldByName(name);
  if (f == nullptr || f->is_repeated() || f->cpp_type() != pb::FieldDescriptor::CPPTYPE_MESSAGE) {
    return InvalidArgument(std::string(what) + " '" + name +
                           "' is not a singular message field of " + d->full_name());
  }
  return f;
}

Result<std::vector<std::pair<std::string, std::string>>> ParseQuery(std::string_view query) {
  std::vector<std::pair<std::string, std::string>> out;
  if (query.empty()) return out;
  for (const std::string& item : Split(query, '&')) {
    if (item.empty()) continue;
    const size_t eq = item.find('=');
    VLMA_ASSIGN_OR_RETURN(std::string key, PercentDecode(item.substr(0, eq), true));
    std::string value;
    if (eq != std::string::npos) {
      VLMA_ASSIGN_OR_RETURN(value, PercentDecode(item.substr(eq + 1), true));
    }
    out.emplace_back(std::move(key), std::move(value));
  }
  return out;
}

Status ApplyBody(const std::string& rule_body, const pb::FieldDescriptor* body_field,
                 const std::string& body, pb::Message* message) {
  if (rule_body.empty()) {
    if (!IsBlank(body)) return InvalidArgument("this method takes no request body");
    return Status::Ok();
  }
  pb::Message* target = message;
  if (body_field != nullptr) target = message->GetReflection()->MutableMessage(message, body_field);
  pb::util::JsonParseOptions options;
  options.ignore_unknown_fields = false;
  const auto st = pb::util::JsonStringToMessage(IsBlank(body) ? "{}" : body, target, options);
  if (!st.ok()) return InvalidArgument("request body: " + std::string(st.message()));
  return Status::Ok();
}

/// Path variables, then query parameters (each field at most once unless repeated).
Status ApplyPath(const std::vector<std::pair<std::string, std::string>>& bindings,
                 std::string_view raw_query, const std::string& rule_body, pb::Message* message) {
  std::set<std::string> bound;
  for (const auto& [field, value] : bindings) {
    VLMA_ASSIGN_OR_RETURN(FieldRef ref, ResolveMutable(message, field));
    Status st = SetScalar(ref, value);
    if (!st.ok()) return st.WithContext("path variable {" + field + "}");
    bound.insert(ref.canonical);
  }
  VLMA_ASSIGN_OR_RETURN(auto params, ParseQuery(raw_query));
  if (!params.empty() && rule_body == "*") {
    return InvalidArgument("query parameters are not accepted: the body carries the request");
  }
  for (const auto& [key, value] : params) {
    Result<FieldRef> ref = ResolveMutable(message, key);
    if (!ref.ok()) return ref.status().WithContext("query parameter '" + key + "'");
    if (!ref->field->is_repeated() && !bound.insert(ref->canonical).second) {
      return InvalidArgument("query parameter '" + key + "' is given twice or bound by the path");
    }
    Status st = SetScalar(*ref, value);
    if (!st.ok()) return st.WithContext("query parameter '" + key + "'");
  }
  return Status::Ok();
}

}  // namespace

RestGateway::RestGateway(std::shared_ptr<grpc::Channel> channel, GatewayOptions options)
    : channel_(std::move(channel)), options_(options) {}

RestGateway::~RestGateway() = default;

Result<std::unique_ptr<RestGateway>> RestGateway::Create(
    const std::vector<const pb::ServiceDescriptor*>& services,
    std::shared_ptr<grpc::Channel> channel, GatewayOptions options, MetricsRegistry* metrics) {
  VLMA_RETURN_IF_ERROR(options.Validate());
  if (channel == nullptr) return InvalidArgument("RestGateway needs a channel");
  std::unique_ptr<RestGateway> g(new RestGateway(std::move(channel), options));
  if (metrics != nullptr) {
    VLMA_ASSIGN_OR_RETURN(g->rpc_metrics_, RpcMetrics::Register(metrics));
  }
  for (const pb::ServiceDescriptor* s : services) {
    if (s == nullptr) return InvalidArgument("RestGateway: null service descriptor");
    VLMA_RETURN_IF_ERROR(g->AddRoutes(s));
  }
  return Result<std::unique_ptr<RestGateway>>(std::move(g));
}

Status RestGateway::AddRoutes(const pb::ServiceDescriptor* service) {
  for (int i = 0; i < service->method_count(); ++i) {
    const pb::MethodDescriptor* m = service->method(i);
    if (!m->options().HasExtension(google::api::http)) continue;
    const google::api::HttpRule& rule = m->options().GetExtension(google::api::http);
    if (m->client_streaming()) {
      return InvalidArgument(m->full_name() + ": client-streaming methods have no REST mapping");
    }
    std::vector<const google::api::HttpRule*> rules = {&rule};
    for (const auto& extra : rule.additional_bindings()) rules.push_back(&extra);
    for (const google::api::HttpRule* r : rules) {
      auto route = std::make_unique<Route>();
      route->method = m;
      route->info.grpc_method = "/" + service->full_name() + "/" + m->name();
      route->info.server_streaming = m->server_streaming();
      route->info.body = r->body();
      Status st = RulePattern(*r, &route->info.http_method, &route->info.path_template);
      if (st.ok()) {
        Result<PathTemplate> t = ParsePathTemplate(route->info.path_template);
        st = t.ok() ? CheckPathFields(m->input_type(), *t) : t.status();
        if (t.ok()) route->tmpl = std::move(*t);
      }
      if (st.ok() && !r->body().empty() && r->body() != "*") {
        Result<const pb::FieldDescriptor*> f = MessageField(m->input_type(), r->body(), "body");
        st = f.status();
        if (f.ok()) route->body_field = *f;
      }
      route->reply.output = m->output_type();
      if (st.ok() && !r->response_body().empty()) {
        Result<const pb::FieldDescriptor*> f =
            MessageField(m->output_type(), r->response_body(), "response_body");
        st = f.status();
        if (f.ok()) route->reply.response_body = *f;
      }
      if (!st.ok()) return st.WithContext(m->full_name());
      route->reply.print.preserve_proto_field_names = options_.preserve_proto_field_names;
      route->reply.print.always_print_primitive_fields = options_.always_print_primitive_fields;
      routes_.push_back(std::move(route));
    }
  }
  return Status::Ok();
}

std::vector<RouteInfo> RestGateway::routes() const {
  std::vector<RouteInfo> out;
  for (const auto& r : routes_) out.push_back(r->info);
  return out;
}

Result<RestGateway::Match> RestGateway::FindRoute(const std::string& method,
                                                  const std::string& path,
                                                  std::vector<std::string>* allowed) const {
  if (path.empty() || path[0] != '/') return NotFound("no route");
  const std::vector<std::string> segments = Split(std::string_view(path).substr(1), '/');
  std::vector<Match> hits;
  for (const auto& route : routes_) {
    std::vector<std::string> segs = segments;
    if (!route->tmpl.verb.empty()) {
      const std::string suffix = ":" + route->tmpl.verb;
      std::string& last = segs.back();
      if (last.size() <= suffix.size() ||
          last.compare(last.size() - suffix.size(), suffix.size(), suffix) != 0) {
        continue;
      }
      last.resize(last.size() - suffix.size());
    }
    Match m{route.get(), {}};
    if (MatchPathTemplate(route->tmpl, segs, &m.bindings)) hits.push_back(std::move(m));
  }
  const bool any_verb = std::any_of(hits.begin(), hits.end(),
                                    [](const Match& m) { return !m.route->tmpl.verb.empty(); });
  if (any_verb) {
    hits.erase(std::remove_if(hits.begin(), hits.end(),
                              [](const Match& m) { return m.route->tmpl.verb.empty(); }),
               hits.end());
  }
  const Match* best = nullptr;
  for (const Match& m : hits) {
    if (m.route->info.http_method != method) {
      if (std::find(allowed->begin(), allowed->end(), m.route->info.http_method) ==
          allowed->end()) {
        allowed->push_back(m.route->info.http_method);
      }
      continue;
    }
    if (best == nullptr || m.route->tmpl.literal_count() > best->route->tmpl.literal_count()) {
      best = &m;
    }
  }
  if (best == nullptr) return NotFound("no route");
  allowed->clear();
  return *best;
}

HttpResponse RestGateway::Handle(const HttpRequest& http) const {
  const size_t q = http.target.find('?');
  const std::string path = http.target.substr(0, q);
  const std::string_view query =
      q == std::string::npos ? std::string_view() : std::string_view(http.target).substr(q + 1);
  std::vector<std::string> allowed;
  Result<Match> match = FindRoute(http.method, path, &allowed);
  if (!match.ok() && allowed.empty()) {
    return ErrorResponse(grpc::StatusCode::NOT_FOUND, "no route for " + http.method + " " + path);
  }
  if (!match.ok()) {
    std::string allow;
    for (const std::string& a : allowed) allow += (allow.empty() ? "" : ", ") + a;
    HttpResponse r = ErrorResponse(
        grpc::StatusCode::UNIMPLEMENTED,
        "method " + http.method + " not allowed for " + path + " (allowed: " + allow + ")", 405);
    r.headers.emplace_back("Allow", allow);
    return r;
  }
  const Route& route = *match->route;
  const pb::Message* proto =
      pb::MessageFactory::generated_factory()->GetPrototype(route.method->input_type());
  std::unique_ptr<pb::Message> request(proto->New());
  Status st = ApplyBody(route.info.body, route.body_field, http.body, request.get());
  if (st.ok()) st = ApplyPath(match->bindings, query, route.info.body, request.get());
  HttpResponse r;
  if (!st.ok()) {
    rpc_metrics_.Record("rest", route.info.grpc_method, "INVALID_ARGUMENT", 0.0);
    r = ErrorResponse(grpc::StatusCode::INVALID_ARGUMENT, st.message());
  } else if (route.info.server_streaming) {
    r = CallStreaming(route, std::move(request), http);
  } else {
    r = Call(route, std::move(request), http);
  }
  r.grpc_method = route.info.grpc_method;
  return r;
}

grpc::Status GenericUnaryCall(const std::shared_ptr<grpc::Channel>& channel, grpc::ClientContext* ctx,
                              const std::string& method, const grpc::ByteBuffer& request, grpc::ByteBuffer* reply) {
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

HttpResponse RestGateway::Call(const Route& route, std::unique_ptr<pb::Message> request,
                               const HttpRequest& http) const {
  const auto start = Clock::now();
  grpc::ClientContext ctx;
  PrepareContext(&ctx, http);
  grpc::ByteBuffer reply;
  const grpc::Status status = GenericUnaryCall(channel_, &ctx, route.info.grpc_method, ToByteBuffer(*request), &reply);
  const double seconds = std::chrono::duration<double>(Clock::now() - start).count();
  rpc_metrics_.Record("rest", route.info.grpc_method, GrpcCodeName(status.error_code()), seconds);
  if (!status.ok()) return ErrorResponse(status.error_code(), status.error_message());
  Result<std::string> json = ReplyToJson(route.reply, reply);
  if (!json.ok()) return ErrorResponse(grpc::StatusCode::INTERNAL, json.status().message());
  HttpResponse r;
  r.body = std::move(*json);
  return r;
}

HttpResponse RestGateway::CallStreaming(const Route& route, std::unique_ptr<pb::Message> request,
                                        const HttpRequest& http) const {
  auto stream = std::make_shared<GrpcResponseStream>(channel_, route.info.grpc_method, route.reply,
                                                     rpc_metrics_);
  const grpc::Status status = stream->Start(*request, http);
  if (!status.ok()) return ErrorResponse(status.error_code(), status.error_message());
  HttpResponse r;
  r.content_type = "application/x-ndjson";
  r.stream = std::move(stream);
  return r;
}

}  // namespace vlma::server
