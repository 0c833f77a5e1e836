#include "align/features.h"

#include <algorithm>
#include <bit>
#include <cstring>
#include <numeric>
#include <string>

#include <opencv2/core.hpp>
#include <opencv2/features2d.hpp>
#include <opencv2/imgproc.hpp>

namespace vlma {
namespace {

Status CheckImage(const Image& image) {
  if (image.width <= 0 || image.height <= 0 || image.empty()) {
    return InvalidArgument("ExtractOrb: empty image");
  }
  if (image.channels != 1 && image.channels != 3) {
    return InvalidArgument("ExtractOrb: expected 1 (gray) or 3 (BGR) channels, got " +
                           std::to_string(image.channels));
  }
  const size_t expected = static_cast<size_t>(image.width) * static_cast<size_t>(image.height) *
                          static_cast<size_t>(image.channels);
  if (image.data.size() != expected) {
    return InvalidArgument("ExtractOrb: image data holds " + std::to_string(image.data.size()) +
                           " bytes, expected width*height*channels = " + std::to_string(expected));
  }
  return Status::Ok();
}

/// Gray view (or converted copy) of an Image; never writes into image.data.
cv::Mat ToGray(const Image& image) {
  // cv::Mat has no const constructor; the view is only read.
  cv::Mat view(image.height, image.width, CV_8UC(image.channels),
               const_cast<std::uint8_t*>(image.data.data()));
  if (image.channels == 1) return view;
  cv::Mat gray;
  cv::cvtColor(view, gray, cv::COLOR_BGR2GRAY);
  return gray;
}

/// Indices of the `limit` strongest keypoints, in their original order. OpenCV's ORB splits
/// the budget over pyramid levels and keeps ties, so it can return a few more than asked.
std::vector<size_t> StrongestFirst(const std::vector<cv::KeyPoint>& keypoints, size_t limit) {
  std::vector<size_t> order(keypoints.size());
  std::iota(order.begin(), order.end(), size_t{0});
  if (order.size() <= limit) return order;
  std::stable_sort(order.begin(), order.end(), [&](size_t a, size_t b) {
    return keypoints[a].response > keypoints[b].response;
  });
  order.resize(limit);
  std::sort(order.begin(), order.end());
  return order;
}

Keypoint FromCv(const cv::KeyPoint& k) {
  return Keypoint{k.pt.x, k.pt.y, k.size, k.angle, k.response, k.octave};
}

}  // namespace

Status OrbOptions::Validate() const {
  if (max_features <= 0) return InvalidArgument("OrbOptions.max_features must be > 0");
  if (!(scale_factor > 1.0) || scale_factor > 4.0) {
    return InvalidArgument("OrbOptions.scale_factor must lie in (1, 4]");
  }
  if (num_levels < 1 || num_levels > 32) {
    return InvalidArgument("OrbOptions.num_levels must lie in [1, 32]");
  }
  if (patch_size < 2) return InvalidArgument("OrbOptions.patch_size must be >= 2");
  if (edge_threshold < 0) return InvalidArgument("OrbOptions.edge_threshold must be >= 0");
  if (fast_threshold < 1 || fast_threshold > 254) {
    return InvalidArgument("OrbOptions.fast_threshold must lie in [1, 254]");
  }
  return Status::Ok();
}

Status Features::Validate() const {
  if (keypoints.size() != descriptors.size()) {
    return InvalidArgument("Features: " + std::to_string(keypoints.size()) + " keypoints but " +
                           std::to_string(descriptors.size()) + " descriptors");
  }
  return Status::Ok();
}

Result<Features> ExtractOrb(const Image& image, const OrbOptions& options) {
  VLMA_RETURN_IF_ERROR(options.Validate());
  VLMA_RETURN_IF_ERROR(CheckImage(image));

  const cv::Ptr<cv::ORB> orb = cv::ORB::create(
      options.max_features, static_cast<float>(options.scale_factor), options.num_levels,
      options.edge_threshold, /*firstLevel=*/0, /*WTA_K=*/2,
      options.score == OrbOptions::Score::kFast ? cv::ORB::FAST_SCORE : cv::ORB::HARRIS_SCORE,
      options.patch_size, options.fast_threshold);

  std::vector<cv::KeyPoint> cv_keypoints;
  cv::Mat cv_descriptors;
  try {
    orb->detectAndCompute(ToGray(image), cv::noArray(), cv_keypoints, cv_descriptors);
  } catch (const cv::Exception& e) {
    return Internal(std::string("ExtractOrb: OpenCV failed: ") + e.what());
  }

  Features out;
  if (cv_keypoints.empty() || cv_descriptors.empty()) return out;
  if (cv_descriptors.type() != CV_8U || cv_descriptors.cols != 32 ||
      static_cast<size_t>(cv_descriptors.rows) != cv_keypoints.size()) {
    return Internal("ExtractOrb: unexpected descriptor matrix from OpenCV");
  }
  const std::vector<size_t> kept =
      StrongestFirst(cv_keypoints, static_cast<size_t>(options.max_features));
  out.keypoints.reserve(kept.size());
  out.descriptors.resize(kept.size());
  for (size_t k = 0; k < kept.size(); ++k) {
    out.keypoints.push_back(FromCv(cv_keypoints[kept[k]]));
    std::memcpy(out.descriptors[k].data(),
                cv_descriptors.ptr<std::uint8_t>(static_cast<int>(kept[k])), sizeof(Descriptor));
  }
  return out;
}

// Hamming distance is the hot loop of matching and quantisation. The public functions are
// built twice, with and without the POPCNT instruction, and picked at load time (GCC
// function multi-versioning): a generic x86-64 build still runs at hardware popcount speed,
// about 5x the portable bit-twiddling. The batch form amortises the dispatch.
#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__) && defined(__linux__)
#define VLMA_POPCNT_CLONES __attribute__((target_clones("popcnt", "default")))
#else
#define VLMA_POPCNT_CLONES
#endif

namespace {
[[gnu::always_inline]] inline int Distance(const Descriptor& a, const Descriptor& b) {
  int distance = 0;
  for (size_t offset = 0; offset < a.size(); offset += sizeof(std::uint64_t)) {
    std::uint64_t wa = 0;
    std::uint64_t wb = 0;
    std::memcpy(&wa, a.data() + offset, sizeof(wa));
    std::memcpy(&wb, b.data() + offset, sizeof(wb));
    distance += std::popcount(wa ^ wb);
  }
  return distance;
}
}  // namespace

VLMA_POPCNT_CLONES
int HammingDistance(const Descriptor& a, const Descriptor& b) { return Distance(a, b); }

VLMA_POPCNT_CLONES
void HammingDistances(const Descriptor& query, std::span<const Descriptor> targets, int* distances) {
  for (size_t j = 0; j < targets.size(); ++j) distances[j] = Distance(query, targets[j]);
}

}  // namespace vlma
