// REST gateway, routing half: path templates (parse, match, percent-decoding) and the
// text helpers the gateway's files share (server/rest_internal.h).
#include <algorithm>
#include <string>
#include <string_view>
#include <vector>

#include "server/rest_gateway.h"
#include "server/rest_internal.h"

namespace vlma::server {

namespace rest_internal {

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

}  // namespace rest_internal

namespace {

using rest_internal::Split;

int HexValue(char c) {
  if (c >= '0' && c <= '9') return c - '0';
  if (c >= 'a' && c <= 'f') return c - 'a' + 10;
  if (c >= 'A' && c <= 'F') return c - 'A' + 10;
  return -1;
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

}  // namespace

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

}  // namespace vlma::server
