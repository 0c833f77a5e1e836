// OpenBag: which reader a path needs, by its content.
#include <algorithm>
#include <cstring>
#include <fstream>

#include "io/bag/readers.h"

namespace vlma::bag {

std::string NormalizeType(const std::string& type) {
  const std::size_t at = type.find("/msg/");
  return at == std::string::npos ? type : type.substr(0, at) + "/" + type.substr(at + 5);
}

void MergeTopicInfo(TopicInfo& into, const TopicInfo& from) {
  if (into.name.empty()) {
    into = from;
    return;
  }
  if (from.count > 0) {
    into.first = into.count ? std::min(into.first, from.first) : from.first;
    into.last = into.count ? std::max(into.last, from.last) : from.last;
  }
  into.count += from.count;
  into.bytes += from.bytes;
}

bool LooksLikeBag(const std::filesystem::path& path) {
  std::error_code ec;
  if (std::filesystem::is_directory(path, ec)) {
    return std::filesystem::exists(path / "metadata.yaml", ec) && !std::filesystem::exists(path / "trajectory.tum", ec);
  }
  const std::string ext = path.extension().string();
  return ext == ".bag" || ext == ".mcap" || ext == ".db3";
}

Result<std::unique_ptr<BagReader>> OpenBag(const std::filesystem::path& path) {
  std::error_code ec;
  if (!std::filesystem::exists(path, ec)) return NotFound("no such bag: " + path.string());
  if (std::filesystem::is_directory(path, ec)) {
    VLMA_ASSIGN_OR_RETURN(const std::filesystem::path file, Rosbag2File(path));
    return OpenBag(file);
  }
  std::ifstream in(path, std::ios::binary);
  char head[16] = {};
  in.read(head, sizeof head);
  const auto got = static_cast<std::size_t>(in.gcount());
  if (got >= 13 && std::memcmp(head, "#ROSBAG V2.0\n", 13) == 0) return OpenRos1(path);
  if (got >= 12 && std::memcmp(head, "#ROSBAG V", 9) == 0) {
    return InvalidArgument(path.string() + ": ROS 1 bag format " + std::string(head + 8, 4) +
                           " is not supported (only V2.0; migrate it with `rosbag fix`)");
  }
  if (got >= 8 && std::memcmp(head, "\x89MCAP0\r\n", 8) == 0) return OpenMcap(path);
  if (got >= 16 && std::memcmp(head, "SQLite format 3", 16) == 0) return OpenDb3(path);
  return InvalidArgument(path.string() + " is not a ROS 1 bag, an MCAP file or a rosbag2 SQLite file (" +
                         std::to_string(got) + " bytes read, no known magic)");
}

}  // namespace vlma::bag
