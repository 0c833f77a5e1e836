#include "io/image.h"

#include <algorithm>
#include <array>
#include <cctype>
#include <cstring>
#include <fstream>
#include <iterator>
#include <string>

#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

namespace vlma {
namespace {

// EXIF orientation is ignored on purpose: calibration describes the sensor's pixel grid,
// and ProbeImageSize (which reads only the header) must agree with ReadImage.
int DecodeFlags(bool grayscale) {
  return (grayscale ? cv::IMREAD_GRAYSCALE : cv::IMREAD_COLOR) | cv::IMREAD_IGNORE_ORIENTATION;
}

/// 'path' for messages (built by appending: GCC 12 warns falsely on "'" + temporary).
std::string Quoted(const std::filesystem::path& path) {
  std::string s(1, '\'');
  s += path.string();
  s += '\'';
  return s;
}

Result<std::vector<std::uint8_t>> ReadBytes(const std::filesystem::path& path) {
  std::error_code ec;
  if (!std::filesystem::exists(path, ec)) return NotFound(Quoted(path) + "' does not exist");
  if (std::filesystem::is_directory(path, ec)) {
    return InvalidArgument(Quoted(path) + "' is a directory, expected an image file");
  }
  std::ifstream in(path, std::ios::binary);
  if (!in) return NotFound("cannot open '" + path.string() + "'");
  std::vector<std::uint8_t> bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  if (in.bad()) return DataLoss("error while reading '" + path.string() + "'");
  return bytes;
}

Result<Image> FromMat(const cv::Mat& mat) {
  if (mat.depth() != CV_8U || (mat.channels() != 1 && mat.channels() != 3)) {
    return Internal("decoded image is not 8-bit gray or BGR");
  }
  Image image;
  image.width = mat.cols;
  image.height = mat.rows;
  image.channels = mat.channels();
  const size_t row_bytes = static_cast<size_t>(mat.cols) * mat.channels();
  image.data.resize(row_bytes * mat.rows);
  for (int y = 0; y < mat.rows; ++y) std::memcpy(image.row(y), mat.ptr(y), row_bytes);
  return image;
}

Status CheckImage(const Image& image) {
  if (image.width <= 0 || image.height <= 0) {
    return InvalidArgument("image size must be positive, got " + std::to_string(image.width) + "x" +
                           std::to_string(image.height));
  }
  if (image.channels != 1 && image.channels != 3) {
    return InvalidArgument("image must have 1 or 3 channels, got " + std::to_string(image.channels));
  }
  const size_t expected = static_cast<size_t>(image.width) * image.height * image.channels;
  if (image.data.size() != expected) {
    return InvalidArgument("image data has " + std::to_string(image.data.size()) + " bytes, expected " +
                           std::to_string(expected) + " for " + std::to_string(image.width) + "x" +
                           std::to_string(image.height) + "x" + std::to_string(image.channels));
  }
  return Status::Ok();
}

/// Wraps the image's bytes without copying (OpenCV only reads them).
cv::Mat AsMat(const Image& image) {
  return cv::Mat(image.height, image.width, image.channels == 1 ? CV_8UC1 : CV_8UC3,
                 const_cast<std::uint8_t*>(image.data.data()));
}

Result<std::vector<std::uint8_t>> Encode(const Image& image, const std::string& ext, int jpeg_quality) {
  VLMA_RETURN_IF_ERROR(CheckImage(image));
  if (jpeg_quality < 1 || jpeg_quality > 100) {
    return InvalidArgument("jpeg quality must be in [1, 100], got " + std::to_string(jpeg_quality));
  }
  std::vector<int> params;
  if (ext == ".jpg") params = {cv::IMWRITE_JPEG_QUALITY, jpeg_quality};
  std::vector<std::uint8_t> bytes;
  try {
    if (!cv::imencode(ext, AsMat(image), bytes, params)) return Internal("cannot encode image as " + ext);
  } catch (const cv::Exception& e) {
    return Internal("cannot encode image as " + ext + ": " + e.what());
  }
  return bytes;
}

std::uint32_t BigEndian(const std::uint8_t* p, int n) {
  std::uint32_t v = 0;
  for (int k = 0; k < n; ++k) v = (v << 8) | p[k];
  return v;
}

Result<ImageSize> ProbePng(std::ifstream& in, const std::string& src) {
  // Signature (8), then the IHDR chunk: length (4), "IHDR", width (4), height (4).
  std::array<std::uint8_t, 24> h{};
  in.read(reinterpret_cast<char*>(h.data()), h.size());
  if (in.gcount() != static_cast<std::streamsize>(h.size())) return DataLoss(src + ": truncated PNG header");
  if (std::memcmp(h.data() + 12, "IHDR", 4) != 0) return DataLoss(src + ": PNG does not start with an IHDR chunk");
  const std::uint32_t w = BigEndian(h.data() + 16, 4), hh = BigEndian(h.data() + 20, 4);
  if (w == 0 || hh == 0 || w > 0x7fffffff || hh > 0x7fffffff) {
    return DataLoss(src + ": PNG IHDR has an invalid size " + std::to_string(w) + "x" + std::to_string(hh));
  }
  return ImageSize{static_cast<int>(w), static_cast<int>(hh)};
}

bool IsSofMarker(std::uint8_t m) {
  // SOF0..SOF15 except DHT (C4), JPG (C8) and DAC (CC).
  return m >= 0xC0 && m <= 0xCF && m != 0xC4 && m != 0xC8 && m != 0xCC;
}

Result<ImageSize> ProbeJpeg(std::ifstream& in, const std::string& src) {
  in.seekg(2);  // after SOI
  for (int segments = 0; segments < 4096; ++segments) {
    std::uint8_t b = 0;
    // A marker is 0xFF (possibly repeated as fill) followed by the marker code.
    char c = 0;
    if (!in.get(c)) break;
    if (static_cast<std::uint8_t>(c) != 0xFF) return DataLoss(src + ": corrupt JPEG: expected a marker");
    do {
      if (!in.get(c)) return DataLoss(src + ": truncated JPEG header");
      b = static_cast<std::uint8_t>(c);
    } while (b == 0xFF);
    if (b == 0xD8 || b == 0x01 || (b >= 0xD0 && b <= 0xD7)) continue;  // no length field
    if (b == 0xD9 || b == 0xDA) return DataLoss(src + ": JPEG has no frame header (SOF) before its image data");
    std::array<std::uint8_t, 2> len_bytes{};
    if (!in.read(reinterpret_cast<char*>(len_bytes.data()), 2)) return DataLoss(src + ": truncated JPEG header");
    const std::uint32_t length = BigEndian(len_bytes.data(), 2);
    if (length < 2) return DataLoss(src + ": corrupt JPEG segment length");
    if (IsSofMarker(b)) {
      std::array<std::uint8_t, 5> sof{};  // precision, height (2), width (2)
      if (length < 7 || !in.read(reinterpret_cast<char*>(sof.data()), sof.size())) {
        return DataLoss(src + ": truncated JPEG frame header");
      }
      const int height = static_cast<int>(BigEndian(sof.data() + 1, 2));
      const int width = static_cast<int>(BigEndian(sof.data() + 3, 2));
      if (width == 0 || height == 0) {
        return DataLoss(src + ": JPEG frame header has size " + std::to_string(width) + "x" + std::to_string(height));
      }
      return ImageSize{width, height};
    }
    in.seekg(length - 2, std::ios::cur);
    if (!in) return DataLoss(src + ": truncated JPEG header");
  }
  return DataLoss(src + ": truncated JPEG header (no frame header found)");
}

std::string LowerExtension(const std::filesystem::path& path) {
  std::string ext = path.extension().string();
  std::transform(ext.begin(), ext.end(), ext.begin(), [](unsigned char ch) { return std::tolower(ch); });
  return ext;
}

}  // namespace

Result<Image> DecodeImage(const std::vector<std::uint8_t>& bytes, bool grayscale) {
  if (bytes.empty()) return DataLoss("cannot decode an empty image buffer");
  cv::Mat mat;
  try {
    mat = cv::imdecode(cv::Mat(1, static_cast<int>(bytes.size()), CV_8UC1, const_cast<std::uint8_t*>(bytes.data())),
                       DecodeFlags(grayscale));
  } catch (const cv::Exception& e) {
    return DataLoss(std::string("cannot decode image: ") + e.what());
  }
  if (mat.empty()) return DataLoss("cannot decode image (" + std::to_string(bytes.size()) + " bytes): not a valid PNG/JPEG");
  return FromMat(mat);
}

Result<Image> ReadImage(const std::filesystem::path& path, bool grayscale) {
  VLMA_ASSIGN_OR_RETURN(const auto bytes, ReadBytes(path));
  auto image = DecodeImage(bytes, grayscale);
  if (!image.ok()) return image.status().WithContext(path.string());
  return image;
}

Status WriteImage(const std::filesystem::path& path, const Image& image, int jpeg_quality) {
  std::string ext = LowerExtension(path);
  if (ext == ".jpeg") ext = ".jpg";
  if (ext != ".png" && ext != ".jpg") {
    return InvalidArgument(Quoted(path) + "': unsupported image extension (expected .png, .jpg or .jpeg)");
  }
  auto bytes = Encode(image, ext, jpeg_quality);
  if (!bytes.ok()) return bytes.status().WithContext("cannot write '" + path.string() + "'");
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  if (!out) return FailedPrecondition("cannot open '" + path.string() + "' for writing");
  out.write(reinterpret_cast<const char*>(bytes->data()), static_cast<std::streamsize>(bytes->size()));
  out.close();
  if (!out) return DataLoss("error while writing '" + path.string() + "'");
  return Status::Ok();
}

Result<std::vector<std::uint8_t>> EncodeJpeg(const Image& image, int quality) {
  return Encode(image, ".jpg", quality);
}

Result<ImageSize> ProbeImageSize(const std::filesystem::path& path) {
  const std::string src = path.string();
  std::error_code ec;
  if (!std::filesystem::exists(path, ec)) return NotFound(Quoted(path) + " does not exist");
  std::ifstream in(path, std::ios::binary);
  if (!in) return NotFound("cannot open '" + src + "'");
  std::array<std::uint8_t, 8> magic{};
  in.read(reinterpret_cast<char*>(magic.data()), magic.size());
  const auto got = in.gcount();
  in.clear();
  in.seekg(0);
  static constexpr std::uint8_t kPng[8] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1A, '\n'};
  if (got == 8 && std::memcmp(magic.data(), kPng, 8) == 0) return ProbePng(in, src);
  if (got >= 2 && magic[0] == 0xFF && magic[1] == 0xD8) return ProbeJpeg(in, src);
  return DataLoss(src + ": not a PNG or JPEG file (unknown signature)");
}

Result<ImageSize> VerifyImage(const std::filesystem::path& path, std::int64_t max_pixels) {
  const std::string src = path.string();
  VLMA_ASSIGN_OR_RETURN(const ImageSize size, ProbeImageSize(path));
  const std::int64_t pixels = static_cast<std::int64_t>(size.width) * size.height;
  if (pixels > max_pixels) {
    return DataLoss(src + ": image is " + std::to_string(size.width) + "x" + std::to_string(size.height) + " (" +
                    std::to_string(pixels) + " pixels), more than the limit of " + std::to_string(max_pixels));
  }
  VLMA_ASSIGN_OR_RETURN(const std::vector<std::uint8_t> bytes, ReadBytes(path));
  const bool png = bytes.size() >= 8 && bytes[0] == 0x89;
  if (png) {
    static constexpr std::uint8_t kIend[12] = {0, 0, 0, 0, 'I', 'E', 'N', 'D', 0xAE, 0x42, 0x60, 0x82};
    if (bytes.size() < 8 + 25 + 12 || std::memcmp(bytes.data() + bytes.size() - 12, kIend, 12) != 0) {
      return DataLoss(src + ": truncated PNG (" + std::to_string(bytes.size()) + " bytes, no IEND chunk at the end)");
    }
  } else {
    size_t end = bytes.size();
    while (end > 2 && bytes[end - 1] == 0) --end;  // some cameras pad JPEGs with zeros
    if (end < 4 || bytes[end - 2] != 0xFF || bytes[end - 1] != 0xD9) {
      return DataLoss(src + ": truncated JPEG (" + std::to_string(bytes.size()) +
                      " bytes, no end-of-image marker at the end)");
    }
  }
  auto image = DecodeImage(bytes, true);
  if (!image.ok()) return image.status().WithContext(src);
  if (image->width != size.width || image->height != size.height) {
    return DataLoss(src + ": decodes to " + std::to_string(image->width) + "x" + std::to_string(image->height) +
                    " but its header says " + std::to_string(size.width) + "x" + std::to_string(size.height));
  }
  return size;
}

}  // namespace vlma
