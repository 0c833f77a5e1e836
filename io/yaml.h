#pragma once
/// YAML documents as one small read-only tree for the calibration, metadata and bag
/// readers, parsed by well-kept libraries:
///  - OpenCV FileStorage YAML (first line "%YAML:1.0", `!!opencv-matrix` maps) through
///    cv::FileStorage; node lines come from where each key sits in the text;
///  - every other YAML (ROS camera_info, Kalibr camchains, metadata.yaml, rosbag2
///    metadata.yaml) through yaml-cpp, lines from its marks.
/// Every node remembers its 1-based source line for "<file>:<line>: field '<name>': ..."
/// messages. Duplicate keys are an error (neither library reports them); so are documents
/// of more than 1e6 nodes (alias bombs). Tags are kept as written ("!!opencv-matrix") for
/// yaml-cpp documents, empty for FileStorage ones.
/// Thread safety: reentrant free functions; a YamlNode is an immutable value.

#include <string>
#include <utility>
#include <vector>

#include "core/status.h"

namespace vlma {

struct YamlNode {
  enum class Kind { kNull, kScalar, kSequence, kMap };
  struct Entry;  ///< a mapping's key and value (first, second)
  Kind kind = Kind::kNull;
  std::string scalar;  ///< for kScalar (quotes removed)
  std::string tag;     ///< e.g. "!!opencv-matrix"; empty if none
  std::vector<YamlNode> items;                         ///< for kSequence
  std::vector<Entry> map;                              ///< for kMap, in file order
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

struct YamlNode::Entry {
  std::string first;
  YamlNode second;
};

/// Parses text; `source` names the file in messages. A syntax error is INVALID_ARGUMENT
/// "<source>:<line>:<column>: <the library's reason>".
Result<YamlNode> ParseYaml(const std::string& text, const std::string& source);
/// Reads and parses a file (at most 16 MiB). NOT_FOUND when it does not exist.
Result<YamlNode> ReadYamlFile(const std::string& path);

}  // namespace vlma
