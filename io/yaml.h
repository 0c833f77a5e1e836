#pragma once
/// A small YAML reader for the subset calibration files use: block mappings and sequences
/// (indentation), flow sequences/mappings ([a, b], {k: v}), plain and quoted scalars,
/// comments, '%' directives and '---' (ignored), and tags such as !!opencv-matrix (kept
/// as YamlNode::tag). Every node remembers its source line for error messages.
/// Not supported (rejected with a message): anchors/aliases, multi-line block scalars.

#include <map>
#include <memory>
#include <string>
#include <vector>

#include "core/status.h"

namespace vlma {

struct YamlNode {
  enum class Kind { kNull, kScalar, kSequence, kMap };
  Kind kind = Kind::kNull;
  std::string scalar;  ///< for kScalar (quotes removed)
  std::string tag;     ///< e.g. "!!opencv-matrix"; empty if none
  std::vector<YamlNode> items;                         ///< for kSequence
  std::vector<std::pair<std::string, YamlNode>> map;   ///< for kMap, in file order
  int line = 0;  ///< 1-based source line

  bool IsMap() const { return kind == Kind::kMap; }
  bool IsSequence() const { return kind == Kind::kSequence; }
  bool IsScalar() const { return kind == Kind::kScalar; }
  /// Child by key, or nullptr.
  const YamlNode* Find(const std::string& key) const;
  /// Scalar as number; INVALID_ARGUMENT "<source>:<line>: field '<name>' ..." otherwise.
  Result<double> AsDouble(const std::string& source, const std::string& name) const;
  Result<int> AsInt(const std::string& source, const std::string& name) const;
  /// Sequence of numbers (nested sequences flattened, row-major).
  Result<std::vector<double>> AsDoubles(const std::string& source, const std::string& name) const;
};

/// Parses text; `source` names the file in messages.
Result<YamlNode> ParseYaml(const std::string& text, const std::string& source);
Result<YamlNode> ReadYamlFile(const std::string& path);

}  // namespace vlma
