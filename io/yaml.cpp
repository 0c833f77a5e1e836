#include "io/yaml.h"

#include <charconv>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <limits>
#include <string_view>

namespace vlma {
namespace {

constexpr int kMaxDepth = 64;
constexpr std::uintmax_t kMaxFileBytes = 16u << 20;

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

/// Recursive-descent parser over lines. The cursor is (li_, col_); block parsers leave li_
/// at the first line they did not consume.
class Parser {
 public:
  Parser(const std::string& text, std::string source) : source_(std::move(source)) { SplitLines(text); }

  Result<YamlNode> ParseDocument() {
    VLMA_RETURN_IF_ERROR(tab_error_);
    const size_t first = NextContentLine(0);
    if (first == kEnd) {
      YamlNode empty;
      empty.line = 1;
      return empty;
    }
    Seek(first);
    VLMA_ASSIGN_OR_RETURN(YamlNode root, ParseBlock(0));
    const size_t rest = NextContentLine(li_);
    if (rest != kEnd) return Error(lines_[rest].number, "unexpected content (inconsistent indentation?)");
    return root;
  }

 private:
  struct Line {
    int number = 0;
    std::string text;
    int indent = 0;
    bool blank = true;  ///< empty, comment, directive or document marker
  };
  static constexpr size_t kEnd = std::numeric_limits<size_t>::max();

  void SplitLines(const std::string& text) {
    size_t start = 0;
    int number = 0;
    bool ended = false;  // after a "..." document end marker
    if (text.compare(0, 3, "\xEF\xBB\xBF") == 0) start = 3;
    while (start < text.size()) {
      size_t end = text.find('\n', start);
      if (end == std::string::npos) end = text.size();
      Line line;
      line.number = ++number;
      line.text = text.substr(start, end - start);
      if (!line.text.empty() && line.text.back() == '\r') line.text.pop_back();
      start = end + 1;
      size_t i = 0;
      while (i < line.text.size() && (line.text[i] == ' ' || line.text[i] == '\t')) {
        if (line.text[i] == '\t' && tab_error_.ok()) tab_line_ = line.number;
        ++i;
      }
      line.indent = static_cast<int>(i);
      const std::string_view content = std::string_view(line.text).substr(i);
      const bool marker = i == 0 && (content.substr(0, 3) == "---" || content.substr(0, 3) == "...") &&
                          (content.size() == 3 || content[3] == ' ');
      if (i == 0 && content.substr(0, 3) == "..." && marker) ended = true;
      line.blank = ended || content.empty() || content.front() == '#' || (i == 0 && content.front() == '%') || marker;
      if (tab_line_ == line.number && !line.blank && tab_error_.ok()) {
        tab_error_ = Error(line.number, "tab character in indentation (use spaces)");
      }
      lines_.push_back(std::move(line));
    }
  }

  Status Error(int line, const std::string& message) const {
    return InvalidArgument(source_ + ":" + std::to_string(line) + ": " + message);
  }
  Status ErrorHere(const std::string& message) const { return Error(LineNumber(), message); }
  int LineNumber() const {
    if (li_ < lines_.size()) return lines_[li_].number;
    return lines_.empty() ? 1 : lines_.back().number;
  }

  size_t NextContentLine(size_t from) const {
    for (size_t i = from; i < lines_.size(); ++i) {
      if (!lines_[i].blank) return i;
    }
    return kEnd;
  }
  void Seek(size_t line) {
    li_ = line;
    col_ = static_cast<size_t>(lines_[line].indent);
  }

  // --- character access on the current line
  const std::string& Text() const { return lines_[li_].text; }
  char Peek(size_t ahead = 0) const {
    if (li_ >= lines_.size()) return '\0';
    return col_ + ahead < Text().size() ? Text()[col_ + ahead] : '\0';
  }
  void SkipInlineSpaces() {
    while (Peek() == ' ' || Peek() == '\t') ++col_;
  }
  /// End of the line or the start of a comment.
  bool AtLineEnd() const {
    if (li_ >= lines_.size() || col_ >= Text().size()) return true;
    return Text()[col_] == '#' && (col_ == 0 || Text()[col_ - 1] == ' ' || Text()[col_ - 1] == '\t');
  }
  Status FinishLine() {
    SkipInlineSpaces();
    if (!AtLineEnd()) return ErrorHere("unexpected text '" + Shorten(Text().substr(col_)) + "' after the value");
    ++li_;
    col_ = 0;
    return Status::Ok();
  }
  /// Skips spaces, comments and line breaks (inside flow collections). False at end of input.
  bool SkipSpacesAcrossLines() {
    while (li_ < lines_.size()) {
      SkipInlineSpaces();
      if (!AtLineEnd()) return true;
      ++li_;
      col_ = 0;
    }
    return false;
  }

  // --- line classification (from column `col` of line `li`)
  bool IsSequenceItem(size_t li, size_t col) const {
    const std::string& t = lines_[li].text;
    return col < t.size() && t[col] == '-' && (col + 1 == t.size() || t[col + 1] == ' ');
  }
  /// Position of the ':' that ends a block mapping key starting at col, or kEnd.
  size_t FindKeyColon(size_t li, size_t col) const {
    const std::string& t = lines_[li].text;
    if (col >= t.size() || t[col] == '[' || t[col] == '{' || t[col] == '#' || IsSequenceItem(li, col)) return kEnd;
    size_t i = col;
    if (t[i] == '"' || t[i] == '\'') {  // quoted key
      const char quote = t[i++];
      while (i < t.size() && t[i] != quote) i += (t[i] == '\\' && quote == '"') ? 2 : 1;
      if (i >= t.size()) return kEnd;
      ++i;
      while (i < t.size() && t[i] == ' ') ++i;
      return i < t.size() && t[i] == ':' && (i + 1 == t.size() || t[i + 1] == ' ') ? i : kEnd;
    }
    for (; i < t.size(); ++i) {
      if (t[i] == '#' && i > col && t[i - 1] == ' ') return kEnd;
      if (t[i] == ':' && (i + 1 == t.size() || t[i + 1] == ' ' || t[i + 1] == '\t')) return i;
    }
    return kEnd;
  }

  // --- block structure

  Result<YamlNode> ParseBlock(int indent) {
    if (++depth_ > kMaxDepth) return ErrorHere("nesting deeper than " + std::to_string(kMaxDepth) + " levels");
    Result<YamlNode> node = IsSequenceItem(li_, col_)          ? ParseSequence(indent)
                            : FindKeyColon(li_, col_) != kEnd ? ParseMap(indent)
                                                               : ParseInlineValue();
    --depth_;
    return node;
  }

  Result<YamlNode> ParseInlineValue() {
    VLMA_ASSIGN_OR_RETURN(YamlNode node, ParseFlowOrScalar(/*in_flow=*/false));
    VLMA_RETURN_IF_ERROR(FinishLine());
    return node;
  }

  Result<YamlNode> ParseMap(int indent) {
    YamlNode node;
    node.kind = YamlNode::Kind::kMap;
    node.line = LineNumber();
    while (true) {
      const int key_line = LineNumber();
      const size_t colon = FindKeyColon(li_, col_);
      if (colon == kEnd) return ErrorHere("expected 'key: value'");
      std::string key;
      if (Peek() == '"' || Peek() == '\'') {
        VLMA_ASSIGN_OR_RETURN(YamlNode k, ParseQuoted());
        key = k.scalar;
      } else {
        key = Text().substr(col_, colon - col_);
        while (!key.empty() && (key.back() == ' ' || key.back() == '\t')) key.pop_back();
      }
      for (const auto& [existing, value] : node.map) {
        if (existing == key) {
          return Error(key_line, "duplicate key '" + key + "' (first at line " + std::to_string(value.line) + ")");
        }
      }
      col_ = colon + 1;
      VLMA_ASSIGN_OR_RETURN(YamlNode value, ParseValue(indent, /*in_map=*/true));
      if (value.kind == YamlNode::Kind::kNull) value.line = key_line;
      node.map.emplace_back(std::move(key), std::move(value));

      const size_t next = NextContentLine(li_);
      if (next == kEnd || lines_[next].indent < indent) break;
      if (lines_[next].indent > indent) return Error(lines_[next].number, "unexpected indentation");
      if (IsSequenceItem(next, static_cast<size_t>(indent))) {
        return Error(lines_[next].number, "sequence item where a 'key: value' was expected");
      }
      Seek(next);
    }
    return node;
  }

  Result<YamlNode> ParseSequence(int indent) {
    YamlNode node;
    node.kind = YamlNode::Kind::kSequence;
    node.line = LineNumber();
    while (true) {
      const int item_line = LineNumber();
      ++col_;  // past '-'
      SkipInlineSpaces();
      YamlNode item;
      if (!AtLineEnd() && (IsSequenceItem(li_, col_) || FindKeyColon(li_, col_) != kEnd)) {
        // "- - x" or "- key: value": a block collection starting inside this line.
        VLMA_ASSIGN_OR_RETURN(item, ParseBlock(static_cast<int>(col_)));
      } else {
        VLMA_ASSIGN_OR_RETURN(item, ParseValue(indent, /*in_map=*/false));
        if (item.kind == YamlNode::Kind::kNull) item.line = item_line;
      }
      node.items.push_back(std::move(item));

      const size_t next = NextContentLine(li_);
      if (next == kEnd || lines_[next].indent < indent) break;
      if (lines_[next].indent > indent) return Error(lines_[next].number, "unexpected indentation");
      if (!IsSequenceItem(next, static_cast<size_t>(indent))) break;  // e.g. the parent map's next key
      Seek(next);
    }
    return node;
  }

  /// The value after "key:" or "- ": inline, or a nested block on the following lines.
  Result<YamlNode> ParseValue(int parent_indent, bool in_map) {
    SkipInlineSpaces();
    const int line = LineNumber();
    std::string tag;
    if (Peek() == '!') {
      VLMA_ASSIGN_OR_RETURN(tag, ParseTag());
      SkipInlineSpaces();
    }
    if (!AtLineEnd()) {
      VLMA_ASSIGN_OR_RETURN(YamlNode node, ParseInlineValue());
      if (!tag.empty()) node.tag = tag;
      return node;
    }
    ++li_;
    col_ = 0;
    const size_t next = NextContentLine(li_);
    YamlNode node;
    node.line = line;
    if (next != kEnd && lines_[next].indent > parent_indent) {
      Seek(next);
      VLMA_ASSIGN_OR_RETURN(node, ParseBlock(lines_[next].indent));
    } else if (next != kEnd && in_map && lines_[next].indent == parent_indent &&
               IsSequenceItem(next, static_cast<size_t>(parent_indent))) {
      Seek(next);  // "key:\n- a\n- b": a sequence may sit at its key's indentation
      if (++depth_ > kMaxDepth) return ErrorHere("nesting too deep");
      VLMA_ASSIGN_OR_RETURN(node, ParseSequence(parent_indent));
      --depth_;
    }
    if (!tag.empty()) node.tag = tag;
    return node;
  }

  // --- flow collections and scalars

  Result<std::string> ParseTag() {
    const size_t start = col_;
    while (Peek() != '\0' && Peek() != ' ' && Peek() != '\t' && Peek() != '[' && Peek() != '{') ++col_;
    return Text().substr(start, col_ - start);
  }

  Result<YamlNode> ParseFlowOrScalar(bool in_flow) {
    if (++depth_ > kMaxDepth) return ErrorHere("nesting deeper than " + std::to_string(kMaxDepth) + " levels");
    Result<YamlNode> node = ParseFlowOrScalarImpl(in_flow);
    --depth_;
    return node;
  }

  Result<YamlNode> ParseFlowOrScalarImpl(bool in_flow) {
    std::string tag;
    if (Peek() == '!') {
      VLMA_ASSIGN_OR_RETURN(tag, ParseTag());
      if (!in_flow) {
        SkipInlineSpaces();
      } else if (!SkipSpacesAcrossLines()) {
        return ErrorHere("unexpected end of input after tag " + tag);
      }
    }
    const char c = Peek();
    if (c == '&' || c == '*') return ErrorHere("anchors and aliases are not supported");
    if (!in_flow && (c == '|' || c == '>')) return ErrorHere("multi-line block scalars ('|', '>') are not supported");
    Result<YamlNode> node = c == '['                ? ParseFlowSequence()
                            : c == '{'              ? ParseFlowMap()
                            : c == '"' || c == '\'' ? ParseQuoted()
                                                    : ParsePlain(in_flow);
    if (node.ok() && !tag.empty()) node->tag = tag;
    return node;
  }

  Result<YamlNode> ParseFlowSequence() {
    YamlNode node;
    node.kind = YamlNode::Kind::kSequence;
    node.line = LineNumber();
    ++col_;  // '['
    while (true) {
      if (!SkipSpacesAcrossLines()) return Error(node.line, "unterminated '[' (no matching ']')");
      if (Peek() == ']') break;
      VLMA_ASSIGN_OR_RETURN(YamlNode item, ParseFlowOrScalar(/*in_flow=*/true));
      node.items.push_back(std::move(item));
      if (!SkipSpacesAcrossLines()) return Error(node.line, "unterminated '[' (no matching ']')");
      if (Peek() == ']') break;
      if (Peek() != ',') {
        return ErrorHere(std::string("expected ',' or ']' in the flow sequence opened at line ") +
                         std::to_string(node.line) + ", got '" + Peek() + "'");
      }
      ++col_;
    }
    ++col_;  // ']'
    return node;
  }

  Result<YamlNode> ParseFlowMap() {
    YamlNode node;
    node.kind = YamlNode::Kind::kMap;
    node.line = LineNumber();
    ++col_;  // '{'
    while (true) {
      if (!SkipSpacesAcrossLines()) return Error(node.line, "unterminated '{' (no matching '}')");
      if (Peek() == '}') break;
      const int key_line = LineNumber();
      VLMA_ASSIGN_OR_RETURN(YamlNode key, Peek() == '"' || Peek() == '\'' ? ParseQuoted() : ParsePlain(true));
      if (!key.IsScalar()) return ErrorHere("expected a key in a flow mapping");
      SkipInlineSpaces();
      if (Peek() != ':') return ErrorHere("expected ':' after key '" + key.scalar + "'");
      ++col_;
      for (const auto& [existing, value] : node.map) {
        if (existing == key.scalar) return Error(key_line, "duplicate key '" + key.scalar + "'");
      }
      if (!SkipSpacesAcrossLines()) return Error(node.line, "unterminated '{' (no matching '}')");
      YamlNode value;
      value.line = key_line;
      if (Peek() != ',' && Peek() != '}') {
        VLMA_ASSIGN_OR_RETURN(value, ParseFlowOrScalar(/*in_flow=*/true));
      }
      node.map.emplace_back(key.scalar, std::move(value));
      if (!SkipSpacesAcrossLines()) return Error(node.line, "unterminated '{' (no matching '}')");
      if (Peek() == '}') break;
      if (Peek() != ',') {
        return ErrorHere(std::string("expected ',' or '}' in the flow mapping opened at line ") +
                         std::to_string(node.line) + ", got '" + Peek() + "'");
      }
      ++col_;
    }
    ++col_;  // '}'
    return node;
  }

  Result<YamlNode> ParseQuoted() {
    YamlNode node;
    node.kind = YamlNode::Kind::kScalar;
    node.line = LineNumber();
    const char quote = Peek();
    ++col_;
    while (true) {
      if (col_ >= Text().size()) return ErrorHere("unterminated quoted string (multi-line strings are not supported)");
      const char c = Text()[col_++];
      if (c == quote) {
        if (quote == '\'' && Peek() == '\'') {  // '' inside single quotes
          node.scalar += '\'';
          ++col_;
          continue;
        }
        break;
      }
      if (c != '\\' || quote == '\'') {
        node.scalar += c;
        continue;
      }
      const char e = Peek();
      ++col_;
      switch (e) {
        case '\\': node.scalar += '\\'; break;
        case '"': node.scalar += '"'; break;
        case '/': node.scalar += '/'; break;
        case 'n': node.scalar += '\n'; break;
        case 't': node.scalar += '\t'; break;
        case 'r': node.scalar += '\r'; break;
        case '0': node.scalar += '\0'; break;
        default: return ErrorHere(std::string("unsupported escape '\\") + e + "' in a quoted string");
      }
    }
    return node;
  }

  Result<YamlNode> ParsePlain(bool in_flow) {
    YamlNode node;
    node.line = LineNumber();
    const size_t start = col_;
    while (!AtLineEnd()) {
      const char c = Peek();
      if (in_flow && (c == ',' || c == ']' || c == '}' || c == '[' || c == '{')) break;
      if (in_flow && c == ':') {
        const char n = Peek(1);
        if (n == '\0' || n == ' ' || n == ',' || n == ']' || n == '}') break;
      }
      ++col_;
    }
    std::string text = Text().substr(start, col_ - start);
    while (!text.empty() && (text.back() == ' ' || text.back() == '\t')) text.pop_back();
    if (text.empty() || text == "~" || text == "null" || text == "Null" || text == "NULL") return node;
    node.kind = YamlNode::Kind::kScalar;
    node.scalar = std::move(text);
    return node;
  }

  std::string source_;
  std::vector<Line> lines_;
  size_t li_ = 0;
  size_t col_ = 0;
  int depth_ = 0;
  int tab_line_ = 0;
  Status tab_error_;
};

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
  return Parser(text, source).ParseDocument();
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
