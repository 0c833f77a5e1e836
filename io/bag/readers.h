#pragma once
/// The bag backends behind OpenBag (io/bag/bag.h); internal to io/bag/.

#include <filesystem>
#include <memory>

#include "io/bag/bag.h"

namespace vlma::bag {

Result<std::unique_ptr<BagReader>> OpenRos1(const std::filesystem::path& path);
Result<std::unique_ptr<BagReader>> OpenMcap(const std::filesystem::path& path);
Result<std::unique_ptr<BagReader>> OpenDb3(const std::filesystem::path& path);
/// The storage file of a rosbag2 folder, from its metadata.yaml.
Result<std::filesystem::path> Rosbag2File(const std::filesystem::path& dir);

}  // namespace vlma::bag
