#pragma once
/// ORB keypoints and binary descriptors for visual place recognition.
///
/// Extraction wraps OpenCV's ORB inside features.cpp (OpenCV never appears in this header).
/// Pixel coordinates follow core/camera.h: (x, y) = (u, v), origin at the centre of the
/// top-left pixel, in the full-resolution input image whatever the pyramid octave.
/// All functions are pure; ExtractOrb may be called concurrently from several threads.

#include <array>
#include <cstdint>
#include <span>
#include <vector>

#include "core/status.h"
#include "io/image.h"

namespace vlma {

/// ORB detector/descriptor settings. Defaults are the paper's (NOTES.md).
struct OrbOptions {
  enum class Score { kFast, kHarris };

  int max_features = 500;      ///< keypoints kept per image (strongest responses)
  double scale_factor = 1.2;   ///< pyramid decimation ratio between levels, > 1
  int num_levels = 8;          ///< pyramid levels, >= 1
  int patch_size = 31;         ///< pixels; side of the oriented BRIEF patch at level 0
  int edge_threshold = 31;     ///< pixels; border without features, should be >= patch_size
  int fast_threshold = 20;     ///< intensity units (0..255) of the FAST segment test
  Score score = Score::kFast;  ///< how keypoints are ranked (the paper: FAST score)

  /// INVALID_ARGUMENT naming the first out-of-range field.
  Status Validate() const;
};

/// One detected keypoint.
struct Keypoint {
  float x = 0;         ///< pixels, column
  float y = 0;         ///< pixels, row
  float size = 0;      ///< pixels; diameter of the descriptor patch at full resolution
  float angle = 0;     ///< degrees in [0, 360), orientation of the patch (image axes)
  float response = 0;  ///< detector score (larger = stronger), units of OrbOptions::score
  int octave = 0;      ///< pyramid level the keypoint was found at, 0 = full resolution
};

/// 256-bit rBRIEF descriptor (OpenCV bit order).
using Descriptor = std::array<std::uint8_t, 32>;

/// Keypoints and their descriptors; keypoints[i] is described by descriptors[i].
struct Features {
  std::vector<Keypoint> keypoints;
  std::vector<Descriptor> descriptors;

  size_t size() const { return keypoints.size(); }
  bool empty() const { return keypoints.empty(); }
  /// INVALID_ARGUMENT unless keypoints and descriptors have the same length.
  Status Validate() const;
};

/// Detects ORB keypoints and computes descriptors. Colour (BGR, 3 channels) is converted to
/// gray first. INVALID_ARGUMENT for bad options, an empty image, a channel count other than
/// 1 or 3, or a data buffer whose size is not width*height*channels. An image without any
/// texture gives an empty Features, not an error.
Result<Features> ExtractOrb(const Image& image, const OrbOptions& options = {});

/// Number of differing bits between two descriptors, in [0, 256].
int HammingDistance(const Descriptor& a, const Descriptor& b);
/// distances[j] = HammingDistance(query, targets[j]) for every target; `distances` must hold
/// targets.size() ints. The batch form of brute-force matching (one dispatch per row).
void HammingDistances(const Descriptor& query, std::span<const Descriptor> targets, int* distances);

}  // namespace vlma
