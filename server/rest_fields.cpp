// REST gateway, JSON and reflection half: request messages from the JSON body, path
// variables and query parameters (field paths resolved through the descriptors), and
// replies printed as JSON.
#include <google/protobuf/descriptor.h>
#include <google/protobuf/message.h>
#include <google/protobuf/util/json_util.h>

#include <charconv>
#include <cmath>
#include <cstdint>
#include <limits>
#include <set>

#include "server/rest_gateway.h"
#include "server/rest_internal.h"

namespace vlma::server {

namespace pb = google::protobuf;

namespace {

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

}  // namespace

namespace rest_internal {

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

namespace {

/// 'v' (built by appending: GCC 12 warns falsely on "'" + temporary).
std::string Quoted(std::string_view v) {
  std::string s(1, '\'');
  s.append(v);
  s += '\'';
  return s;
}

template <class T>
Result<T> ParseNumber(std::string_view v) {
  T out{};
  const char* end = v.data() + v.size();
  auto [p, ec] = std::from_chars(v.data(), end, out);
  if (v.empty() || ec != std::errc() || p != end) {
    return InvalidArgument(Quoted(v) + " is not a valid number of this type");
  }
  return out;
}

Result<bool> ParseBool(std::string_view v) {
  if (v == "true" || v == "1") return true;
  if (v == "false" || v == "0") return false;
  return InvalidArgument(Quoted(v) + " is not a bool (true/false/1/0)");
}

Result<int> ParseEnum(const pb::FieldDescriptor* f, std::string_view v) {
  if (const pb::EnumValueDescriptor* e = f->enum_type()->FindValueByName(std::string(v))) {
    return e->number();
  }
  Result<int> n = ParseNumber<int>(v);
  if (n.ok() && f->enum_type()->FindValueByNumber(*n) != nullptr) return n;
  return InvalidArgument(Quoted(v) + " is not a value of " + f->enum_type()->full_name());
}

}  // namespace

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
        return InvalidArgument(Quoted(v) + " is out of float range");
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

}  // namespace rest_internal

using rest_internal::FieldRef;
using rest_internal::ResolveMutable;
using rest_internal::SetScalar;

Status SetFieldFromString(pb::Message* message, std::string_view field_path,
                          std::string_view value) {
  VLMA_ASSIGN_OR_RETURN(FieldRef ref, ResolveMutable(message, field_path));
  Status st = SetScalar(ref, value);
  if (!st.ok()) return st.WithContext("field '" + ref.canonical + "'");
  return Status::Ok();
}

}  // namespace vlma::server
