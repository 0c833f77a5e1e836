#include "io/image.h"

#include <gtest/gtest.h>

#include "test_util.h"

namespace vlma {
namespace {

using test::TempDir;
using test::WriteFile;

Image Gradient(int width, int height, int channels) {
  Image img;
  img.width = width;
  img.height = height;
  img.channels = channels;
  img.data.resize(static_cast<size_t>(width) * height * channels);
  for (int y = 0; y < height; ++y) {
    for (int x = 0; x < width; ++x) {
      for (int c = 0; c < channels; ++c) {
        img.row(y)[x * channels + c] = static_cast<std::uint8_t>((x * 4 + y * 2 + c * 60) % 256);
      }
    }
  }
  return img;
}

TEST(Image, PngRoundTripIsLossless) {
  TempDir dir;
  for (int channels : {1, 3}) {
    const Image img = Gradient(37, 23, channels);
    ASSERT_TRUE(WriteImage(dir / "a.png", img).ok());
    auto back = ReadImage(dir / "a.png", /*grayscale=*/channels == 1);
    ASSERT_TRUE(back.ok()) << back.status().ToString();
    EXPECT_EQ(back->width, 37);
    EXPECT_EQ(back->height, 23);
    EXPECT_EQ(back->channels, channels);
    EXPECT_EQ(back->data, img.data);
  }
}

TEST(Image, GrayscaleConversionOnRead) {
  TempDir dir;
  ASSERT_TRUE(WriteImage(dir / "c.png", Gradient(16, 8, 3)).ok());
  auto gray = ReadImage(dir / "c.png");
  ASSERT_TRUE(gray.ok());
  EXPECT_EQ(gray->channels, 1);
  EXPECT_EQ(gray->data.size(), 16u * 8u);
}

TEST(Image, JpegWriteReadAndMemoryCodec) {
  TempDir dir;
  const Image img = Gradient(64, 48, 3);
  for (const char* name : {"a.jpg", "a.jpeg", "A.JPG"}) {
    ASSERT_TRUE(WriteImage(dir / name, img, 95).ok()) << name;
    auto back = ReadImage(dir / name, false);
    ASSERT_TRUE(back.ok()) << back.status().ToString();
    EXPECT_EQ(back->width, 64);
    EXPECT_EQ(back->channels, 3);
    double error = 0;
    for (size_t i = 0; i < img.data.size(); ++i) error += std::abs(back->data[i] - img.data[i]);
    EXPECT_LT(error / img.data.size(), 6.0);
  }
  auto bytes = EncodeJpeg(img, 80);
  ASSERT_TRUE(bytes.ok());
  ASSERT_GT(bytes->size(), 100u);
  EXPECT_EQ((*bytes)[0], 0xFF);
  EXPECT_EQ((*bytes)[1], 0xD8);
  auto decoded = DecodeImage(*bytes);
  ASSERT_TRUE(decoded.ok());
  EXPECT_EQ(decoded->width, 64);
  EXPECT_EQ(decoded->height, 48);
  EXPECT_EQ(decoded->channels, 1);
}

TEST(Image, ProbeMatchesWrittenSizes) {
  TempDir dir;
  const Image img = Gradient(101, 57, 3);
  for (const char* name : {"p.png", "p.jpg"}) {
    ASSERT_TRUE(WriteImage(dir / name, img).ok());
    auto size = ProbeImageSize(dir / name);
    ASSERT_TRUE(size.ok()) << size.status().ToString();
    EXPECT_EQ(size->width, 101) << name;
    EXPECT_EQ(size->height, 57) << name;
  }
}

TEST(Image, ProbeParsesHandMadeJpegSegments) {
  // SOI, an APP1 segment, fill bytes, then a progressive SOF2 with height 123, width 456.
  std::string jpeg = "\xFF\xD8";
  jpeg += std::string("\xFF\xE1\x00\x08" "Exif\0\0", 10);
  jpeg += std::string("\xFF\xFF\xC2\x00\x11\x08\x00\x7B\x01\xC8\x03", 11) + std::string(9, '\x01');
  TempDir dir;
  WriteFile(dir / "h.jpg", jpeg);
  auto size = ProbeImageSize(dir / "h.jpg");
  ASSERT_TRUE(size.ok()) << size.status().ToString();
  EXPECT_EQ(size->width, 456);
  EXPECT_EQ(size->height, 123);
  // DHT (C4) is not a frame header; a JPEG whose scan starts before any SOF is rejected.
  WriteFile(dir / "nosof.jpg", std::string("\xFF\xD8\xFF\xC4\x00\x02\xFF\xDA\x00\x02", 10));
  EXPECT_NE(ProbeImageSize(dir / "nosof.jpg").status().message().find("no frame header"), std::string::npos);
}

TEST(Image, ProbeRejectsDamagedHeaders) {
  TempDir dir;
  ASSERT_TRUE(WriteImage(dir / "g.png", Gradient(20, 10, 1)).ok());
  ASSERT_TRUE(WriteImage(dir / "g.jpg", Gradient(20, 10, 1)).ok());
  const std::string png = test::ReadFile(dir / "g.png");
  const std::string jpg = test::ReadFile(dir / "g.jpg");
  for (size_t cut = 0; cut < 24; ++cut) {
    WriteFile(dir / "t.png", png.substr(0, cut));
    const Status s = ProbeImageSize(dir / "t.png").status();
    EXPECT_EQ(s.code(), StatusCode::kDataLoss) << cut;
    EXPECT_NE(s.message().find("t.png"), std::string::npos);
  }
  const size_t sof = jpg.find("\xFF\xC0");
  ASSERT_NE(sof, std::string::npos);
  for (size_t cut = 0; cut < sof + 9; ++cut) {
    WriteFile(dir / "t.jpg", jpg.substr(0, cut));
    EXPECT_EQ(ProbeImageSize(dir / "t.jpg").status().code(), StatusCode::kDataLoss) << cut;
  }
  std::string zero = png;
  zero[19] = zero[18] = zero[17] = zero[16] = 0;  // width 0
  WriteFile(dir / "z.png", zero);
  EXPECT_NE(ProbeImageSize(dir / "z.png").status().message().find("invalid size 0x10"), std::string::npos);
  for (unsigned seed = 0; seed < 20; ++seed) {
    WriteFile(dir / "r.png", test::RandomBytes(100, seed));
    EXPECT_EQ(ProbeImageSize(dir / "r.png").status().code(), StatusCode::kDataLoss);
    WriteFile(dir / "m.jpg", test::Mutate(jpg, 3, seed));
    (void)ProbeImageSize(dir / "m.jpg").ok();  // any result, no crash
  }
  EXPECT_NE(ProbeImageSize(dir / "r.png").status().message().find("not a PNG or JPEG"), std::string::npos);
  EXPECT_EQ(ProbeImageSize(dir / "missing.png").status().code(), StatusCode::kNotFound);
}

TEST(Image, VerifyRefusesTruncatedAndHugeImages) {
  TempDir dir;
  ASSERT_TRUE(WriteImage(dir / "g.png", Gradient(64, 48, 1)).ok());
  ASSERT_TRUE(WriteImage(dir / "g.jpg", Gradient(64, 48, 3)).ok());
  const std::string png = test::ReadFile(dir / "g.png");
  const std::string jpg = test::ReadFile(dir / "g.jpg");
  ASSERT_TRUE(VerifyImage(dir / "g.png", 1 << 20).ok());
  auto whole = VerifyImage(dir / "g.jpg", 1 << 20);
  ASSERT_TRUE(whole.ok()) << whole.status().ToString();
  EXPECT_EQ(whole->width, 64);
  WriteFile(dir / "p.jpg", jpg + std::string(16, '\0'));
  EXPECT_TRUE(VerifyImage(dir / "p.jpg", 1 << 20).ok()) << "zero padding after the end marker is fine";
  // Cut anywhere after the header: the probe passes, the verification does not.
  for (const size_t cut : {jpg.size() / 2, jpg.size() - 2, jpg.size() - 1}) {
    WriteFile(dir / "t.jpg", jpg.substr(0, cut));
    ASSERT_TRUE(ProbeImageSize(dir / "t.jpg").ok()) << cut;
    const Status s = VerifyImage(dir / "t.jpg", 1 << 20).status();
    EXPECT_EQ(s.code(), StatusCode::kDataLoss) << cut;
    EXPECT_NE(s.message().find("truncated JPEG"), std::string::npos) << s.message();
  }
  for (const size_t cut : {size_t{40}, png.size() / 2, png.size() - 1}) {
    WriteFile(dir / "t.png", png.substr(0, cut));
    const Status s = VerifyImage(dir / "t.png", 1 << 20).status();
    EXPECT_EQ(s.code(), StatusCode::kDataLoss) << cut;
    EXPECT_NE(s.message().find("truncated PNG"), std::string::npos) << s.message();
  }
  // The image data damaged but the end intact: the decode catches it.
  std::string damaged = png;
  for (size_t i = 41; i < damaged.size() - 12; ++i) damaged[i] = static_cast<char>(0x55);
  WriteFile(dir / "d.png", damaged);
  EXPECT_EQ(VerifyImage(dir / "d.png", 1 << 20).status().code(), StatusCode::kDataLoss);
  // A header declaring 30000 x 30000: refused before anything is decoded.
  std::string huge = png;
  const char kSize[8] = {0, 0, 0x75, 0x30, 0, 0, 0x75, 0x30};
  huge.replace(16, 8, kSize, 8);
  WriteFile(dir / "huge.png", huge);
  const Status h = VerifyImage(dir / "huge.png", 50'000'000).status();
  EXPECT_EQ(h.code(), StatusCode::kDataLoss);
  EXPECT_NE(h.message().find("30000x30000 (900000000 pixels), more than the limit of 50000000"), std::string::npos)
      << h.message();
}

TEST(Image, ReadRejectsUndecodableFiles) {
  TempDir dir;
  ASSERT_TRUE(WriteImage(dir / "g.png", Gradient(20, 10, 3)).ok());
  const std::string png = test::ReadFile(dir / "g.png");
  for (size_t cut : {size_t{0}, size_t{8}, size_t{30}, png.size() / 2}) {
    WriteFile(dir / "t.png", png.substr(0, cut));
    const Status s = ReadImage(dir / "t.png").status();
    EXPECT_EQ(s.code(), StatusCode::kDataLoss) << cut;
    EXPECT_NE(s.message().find("t.png"), std::string::npos) << s.message();
  }
  for (unsigned seed = 0; seed < 10; ++seed) {
    WriteFile(dir / "r.jpg", test::RandomBytes(300, seed));
    EXPECT_EQ(ReadImage(dir / "r.jpg").status().code(), StatusCode::kDataLoss);
  }
  ASSERT_TRUE(WriteImage(dir / "g.jpg", Gradient(20, 10, 3)).ok());
  const std::string jpg = test::ReadFile(dir / "g.jpg");
  for (size_t cut = 0; cut < jpg.size(); cut += 37) {
    WriteFile(dir / "t.jpg", jpg.substr(0, cut));
    (void)ReadImage(dir / "t.jpg").ok();  // libjpeg may decode a partial image: any result, no crash
  }
  EXPECT_EQ(DecodeImage({}).status().code(), StatusCode::kDataLoss);
  EXPECT_EQ(ReadImage(dir / "missing.png").status().code(), StatusCode::kNotFound);
}

TEST(Image, WriteRejectsBadInput) {
  TempDir dir;
  Image img = Gradient(4, 4, 3);
  EXPECT_EQ(WriteImage(dir / "a.bmp", img).code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(WriteImage(dir / "a.jpg", img, 0).code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(WriteImage(dir / "a.jpg", img, 101).code(), StatusCode::kInvalidArgument);
  img.data.pop_back();
  EXPECT_NE(WriteImage(dir / "a.png", img).message().find("expected 48"), std::string::npos);
  img = Gradient(4, 4, 2);
  EXPECT_EQ(WriteImage(dir / "a.png", img).code(), StatusCode::kInvalidArgument);
  EXPECT_FALSE(EncodeJpeg(Image{}).ok());
}

}  // namespace
}  // namespace vlma
