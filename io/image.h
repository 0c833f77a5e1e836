#pragma once
/// 8-bit images (gray or BGR), PNG/JPEG read and write (OpenCV inside the .cpp only), and a
/// header-only size probe that reads a few bytes of PNG/JPEG to check sizes cheaply.

#include <cstdint>
#include <filesystem>
#include <vector>

#include "core/status.h"

namespace vlma {

struct Image {
  int width = 0;
  int height = 0;
  int channels = 0;                 ///< 1 = gray, 3 = BGR
  std::vector<std::uint8_t> data;   ///< row-major, interleaved, width*height*channels bytes

  bool empty() const { return data.empty(); }
  std::uint8_t* row(int y) { return data.data() + static_cast<size_t>(y) * width * channels; }
  const std::uint8_t* row(int y) const {
    return data.data() + static_cast<size_t>(y) * width * channels;
  }
};

/// Reads PNG/JPEG. `grayscale` converts colour to gray. DATA_LOSS on undecodable files.
/// Pixels come as stored (EXIF orientation is not applied), so sizes match ProbeImageSize.
Result<Image> ReadImage(const std::filesystem::path& path, bool grayscale = true);
/// Writes by extension (.png, .jpg/.jpeg). jpeg_quality in [1, 100].
Status WriteImage(const std::filesystem::path& path, const Image& image, int jpeg_quality = 92);
/// Encodes to JPEG bytes in memory (thumbnails).
Result<std::vector<std::uint8_t>> EncodeJpeg(const Image& image, int quality = 85);
Result<Image> DecodeImage(const std::vector<std::uint8_t>& bytes, bool grayscale = true);

struct ImageSize {
  int width = 0;
  int height = 0;
};
/// Reads only the header of a PNG or JPEG file. DATA_LOSS if it is neither or is truncated.
Result<ImageSize> ProbeImageSize(const std::filesystem::path& path);
/// Checks that a PNG/JPEG file is whole before anyone relies on it: its header
/// (ProbeImageSize), at most `max_pixels` pixels (checked before decoding: no decompression
/// bombs), its end (JPEG end-of-image marker, PNG IEND chunk: a cut file has neither) and a
/// full decode to the header's size. DATA_LOSS naming the file and the problem.
Result<ImageSize> VerifyImage(const std::filesystem::path& path, std::int64_t max_pixels);

}  // namespace vlma
