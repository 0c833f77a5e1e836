// YAML through yaml-cpp and cv::FileStorage into YamlNode (io/yaml.h).
#include <yaml-cpp/yaml.h>

#include <charconv>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <limits>
#include <opencv2/core.hpp>
#include <regex>
#include <string_view>

#include "io/yaml.h"

namespace vlma {
namespace {

constexpr std::uintmax_t kMaxFileBytes = 16u << 20;
constexpr std::size_t kMaxNodes = 1000000;
constexpr int kMaxDepth = 256;

const char* KindName(YamlNode::Kind kind) {
  switch (kind) {
    case YamlNode::Kind::kNull: return "nothing";
    case YamlNode::Kind::kScalar: return "a scalar";
    case YamlNode::Kind::kSequence: return "a sequence";
    case YamlNode::Kind::kMap: return "a mapping";
  }
  return "?";
}

std::string Shorten(std::string_view s) {
  return s.size() > 40 ? std::string(s.substr(0, 40)) + "..." : std::string(s);
}

std::string At(const std::string& source, int line) { return source + ":" + std::to_string(line) + ": "; }

/// Adds `key` to a mapping, refusing a second one.
Status AddKey(YamlNode& map, const std::string& key, YamlNode value, const std::string& source) {
  for (const auto& [k, v] : map.map) {
    if (k == key) {
      return InvalidArgument(At(source, value.line) + "duplicate key '" + Shorten(key) + "' (first at line " +
                             std::to_string(v.line) + ")");
    }
  }
  map.map.push_back({key, std::move(value)});
  return Status::Ok();
}

// ------------------------------------------------------------------ yaml-cpp

class FromYamlCpp {
 public:
  explicit FromYamlCpp(std::string source) : source_(std::move(source)) {}

  Result<YamlNode> Convert(const YAML::Node& n, int depth) {
    if (++nodes_ > kMaxNodes) return InvalidArgument(source_ + ": more than 1e6 YAML nodes (alias expansion?)");
    if (depth > kMaxDepth) return InvalidArgument(At(source_, n.Mark().line + 1) + "nesting deeper than 256 levels");
    YamlNode out;
    out.line = n.Mark().line + 1;
    out.tag = Tag(n.Tag());
    switch (n.Type()) {
      case YAML::NodeType::Undefined:
      case YAML::NodeType::Null: out.kind = YamlNode::Kind::kNull; break;
      case YAML::NodeType::Scalar:
        out.kind = YamlNode::Kind::kScalar;
        out.scalar = n.Scalar();
        break;
      case YAML::NodeType::Sequence:
        out.kind = YamlNode::Kind::kSequence;
        for (const YAML::Node& item : n) {
          VLMA_ASSIGN_OR_RETURN(YamlNode child, Convert(item, depth + 1));
          out.items.push_back(std::move(child));
        }
        break;
      case YAML::NodeType::Map:
        out.kind = YamlNode::Kind::kMap;
        for (const auto& kv : n) {
          if (!kv.first.IsScalar()) {
            return InvalidArgument(At(source_, kv.first.Mark().line + 1) + "mapping keys must be scalars");
          }
          VLMA_ASSIGN_OR_RETURN(YamlNode child, Convert(kv.second, depth + 1));
          // An empty value's mark is where the next token starts: use the key's line.
          if (child.kind == YamlNode::Kind::kNull || kv.second.Mark().line < 0) child.line = kv.first.Mark().line + 1;
          VLMA_RETURN_IF_ERROR(AddKey(out, kv.first.Scalar(), std::move(child), source_));
        }
        break;
    }
    return out;
  }

 private:
  /// yaml-cpp spells "!!x" as "tag:yaml.org,2002:x" and untagged nodes as "?" or "!".
  static std::string Tag(const std::string& tag) {
    if (tag == "?" || tag == "!") return "";
    constexpr std::string_view kCore = "tag:yaml.org,2002:";
    if (tag.rfind(kCore, 0) == 0) return "!!" + tag.substr(kCore.size());
    return tag;
  }

  std::string source_;
  std::size_t nodes_ = 0;
};

Result<YamlNode> ParseWithYamlCpp(const std::string& text, const std::string& source) {
  YAML::Node root;
  try {
    root = YAML::Load(text);
    return FromYamlCpp(source).Convert(root, 0);
  } catch (const YAML::Exception& e) {
    return InvalidArgument(source + ":" + std::to_string(e.mark.line + 1) + ":" + std::to_string(e.mark.column + 1) +
                           ": " + e.msg);
  } catch (const std::exception& e) {
    return InvalidArgument(source + ": " + e.what());
  }
}

// ------------------------------------------------------------------ cv::FileStorage

/// FileStorage has no source positions: each key's line is where it first appears in the
/// text at or after its parent key (sequence items take their sequence's line).
class FromFileStorage {
 public:
  FromFileStorage(const std::string& text, std::string source) : text_(text), source_(std::move(source)) {}

  Result<YamlNode> Convert(const cv::FileNode& n, std::size_t from, int line, int depth) {
    if (++nodes_ > kMaxNodes) return InvalidArgument(source_ + ": more than 1e6 YAML nodes");
    if (depth > kMaxDepth) return InvalidArgument(At(source_, line) + "nesting deeper than 256 levels");
    YamlNode out;
    out.line = line;
    if (n.isMap()) {
      out.kind = YamlNode::Kind::kMap;
      std::size_t cursor = from;
      for (const cv::FileNode& child : n) {
        const std::string key = child.name();
        const std::size_t at = FindKey(key, cursor);
        const std::size_t child_from = at == std::string::npos ? cursor : at + key.size();
        if (at != std::string::npos) cursor = child_from;
        VLMA_ASSIGN_OR_RETURN(YamlNode value,
                              Convert(child, child_from, at == std::string::npos ? line : LineOf(at), depth + 1));
        VLMA_RETURN_IF_ERROR(AddKey(out, key, std::move(value), source_));
      }
    } else if (n.isSeq()) {
      out.kind = YamlNode::Kind::kSequence;
      for (const cv::FileNode& item : n) {
        VLMA_ASSIGN_OR_RETURN(YamlNode child, Convert(item, from, line, depth + 1));
        out.items.push_back(std::move(child));
      }
    } else if (n.isInt()) {
      out.kind = YamlNode::Kind::kScalar;
      out.scalar = std::to_string(static_cast<int>(n));
    } else if (n.isReal()) {
      out.kind = YamlNode::Kind::kScalar;
      char buf[40];
      const auto [end, ec] = std::to_chars(buf, buf + sizeof buf, static_cast<double>(n));
      out.scalar.assign(buf, ec == std::errc() ? end : buf);
    } else if (n.isString()) {
      out.kind = YamlNode::Kind::kScalar;
      out.scalar = static_cast<std::string>(n);
    }
    return out;
  }

 private:
  /// Offset of `key` used as a mapping key ("key:" after a line start, space, '{' or ',').
  std::size_t FindKey(const std::string& key, std::size_t from) const {
    if (key.empty()) return std::string::npos;
    for (std::size_t at = text_.find(key, from); at != std::string::npos; at = text_.find(key, at + 1)) {
      const char before = at == 0 ? '\n' : text_[at - 1];
      if (before != '\n' && before != ' ' && before != '{' && before != ',' && before != '\t') continue;
      std::size_t after = at + key.size();
      while (after < text_.size() && text_[after] == ' ') ++after;
      if (after < text_.size() && text_[after] == ':') return at;
    }
    return std::string::npos;
  }

  int LineOf(std::size_t offset) const {
    return 1 + static_cast<int>(std::count(text_.begin(), text_.begin() + static_cast<std::ptrdiff_t>(offset), '\n'));
  }

  const std::string& text_;
  std::string source_;
  std::size_t nodes_ = 0;
};

Result<YamlNode> ParseWithFileStorage(const std::string& text, const std::string& source) {
  try {
    cv::FileStorage fs(text, cv::FileStorage::READ | cv::FileStorage::MEMORY | cv::FileStorage::FORMAT_YAML);
    if (!fs.isOpened()) return InvalidArgument(source + ": not an OpenCV FileStorage YAML file");
    return FromFileStorage(text, source).Convert(fs.root(), 0, 1, 0);
  } catch (const cv::Exception& e) {
    // e.func holds "<name>(<line>): <reason>" for parse errors.
    static const std::regex kWhere(R"(\((\d+)\): (.*))");
    std::smatch m;
    if (std::regex_search(e.func, m, kWhere)) return InvalidArgument(source + ":" + m[1].str() + ": " + m[2].str());
    return InvalidArgument(source + ": " + (e.err.empty() ? std::string(e.what()) : e.err));
  }
}

void Flatten(const YamlNode& node, std::vector<const YamlNode*>& out, std::vector<std::string>& names,
             const std::string& name) {
  if (!node.IsSequence()) {
    out.push_back(&node);
    names.push_back(name);
    return;
  }
  for (size_t i = 0; i < node.items.size(); ++i) {
    Flatten(node.items[i], out, names, name + "[" + std::to_string(i) + "]");
  }
}

}  // namespace

const YamlNode* YamlNode::Find(const std::string& key) const {
  for (const auto& [k, v] : map) {
    if (k == key) return &v;
  }
  return nullptr;
}

Result<double> YamlNode::AsDouble(const std::string& source, const std::string& name) const {
  const std::string at = source + ":" + std::to_string(line) + ": field '" + name + "': ";
  if (!IsScalar()) return InvalidArgument(at + "expected a number, got " + KindName(kind));
  std::string_view s = scalar;
  if (!s.empty() && s.front() == '+') s.remove_prefix(1);
  double v = 0;
  const auto [ptr, ec] = std::from_chars(s.data(), s.data() + s.size(), v);
  if (s.empty() || ec != std::errc() || ptr != s.data() + s.size()) {
    return InvalidArgument(at + "not a number '" + Shorten(scalar) + "'");
  }
  if (!std::isfinite(v)) return InvalidArgument(at + "not a finite number '" + scalar + "'");
  return v;
}

Result<int> YamlNode::AsInt(const std::string& source, const std::string& name) const {
  const std::string at = source + ":" + std::to_string(line) + ": field '" + name + "': ";
  if (!IsScalar()) return InvalidArgument(at + "expected an integer, got " + KindName(kind));
  std::string_view s = scalar;
  if (!s.empty() && s.front() == '+') s.remove_prefix(1);
  long long v = 0;
  const auto [ptr, ec] = std::from_chars(s.data(), s.data() + s.size(), v);
  if (s.empty() || ec != std::errc() || ptr != s.data() + s.size()) {
    return InvalidArgument(at + "not an integer '" + Shorten(scalar) + "'");
  }
  if (v < std::numeric_limits<int>::min() || v > std::numeric_limits<int>::max()) {
    return InvalidArgument(at + "integer '" + scalar + "' out of range");
  }
  return static_cast<int>(v);
}

Result<std::vector<double>> YamlNode::AsDoubles(const std::string& source, const std::string& name) const {
  if (!IsSequence()) {
    return InvalidArgument(source + ":" + std::to_string(line) + ": field '" + name +
                           "': expected a sequence of numbers, got " + KindName(kind));
  }
  std::vector<const YamlNode*> leaves;
  std::vector<std::string> names;
  Flatten(*this, leaves, names, name);
  std::vector<double> values;
  values.reserve(leaves.size());
  for (size_t i = 0; i < leaves.size(); ++i) {
    VLMA_ASSIGN_OR_RETURN(const double v, leaves[i]->AsDouble(source, names[i]));
    values.push_back(v);
  }
  return values;
}

Result<YamlNode> ParseYaml(const std::string& text, const std::string& source) {
  std::string_view body = text;
  if (body.rfind("\xEF\xBB\xBF", 0) == 0) body.remove_prefix(3);  // UTF-8 byte order mark
  if (body.rfind("%YAML:", 0) == 0) return ParseWithFileStorage(std::string(body), source);
  return ParseWithYamlCpp(std::string(body), source);
}

Result<YamlNode> ReadYamlFile(const std::string& path) {
  std::error_code ec;
  if (!std::filesystem::exists(path, ec)) return NotFound("'" + path + "' does not exist");
  if (std::filesystem::is_directory(path, ec)) return InvalidArgument("'" + path + "' is a directory, expected a file");
  const auto size = std::filesystem::file_size(path, ec);
  if (!ec && size > kMaxFileBytes) {
    return InvalidArgument("'" + path + "' is " + std::to_string(size) + " bytes, too large for a YAML file");
  }
  std::ifstream in(path, std::ios::binary);
  if (!in) return NotFound("cannot open '" + path + "'");
  const std::string text((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  if (in.bad()) return DataLoss("error while reading '" + path + "'");
  return ParseYaml(text, path);
}

}  // namespace vlma
