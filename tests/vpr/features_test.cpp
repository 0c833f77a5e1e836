#include "align/features.h"

#include <gtest/gtest.h>

#include <random>

#include "test_util.h"

namespace vlma {
namespace {

TEST(Hamming, KnownAnswers) {
  Descriptor zero{};
  Descriptor ones;
  ones.fill(0xFF);
  EXPECT_EQ(HammingDistance(zero, zero), 0);
  EXPECT_EQ(HammingDistance(zero, ones), 256);
  EXPECT_EQ(HammingDistance(ones, zero), 256);

  Descriptor a{};
  a[0] = 0b1011'0001;  // 4 bits
  a[31] = 0x80;        // 1 bit, last byte
  EXPECT_EQ(HammingDistance(a, zero), 5);
  Descriptor b = a;
  b[7] = 0x0F;   // 4 bits at the end of the first 64-bit word
  b[8] = 0x01;   // 1 bit at the start of the second
  EXPECT_EQ(HammingDistance(a, b), 5);

  Descriptor alternating;
  alternating.fill(0xAA);
  Descriptor inverse;
  inverse.fill(0x55);
  EXPECT_EQ(HammingDistance(alternating, inverse), 256);
  EXPECT_EQ(HammingDistance(alternating, zero), 128);
}

TEST(Hamming, MatchesBitByBitCount) {
  std::mt19937_64 rng(7);
  for (int trial = 0; trial < 200; ++trial) {
    const Descriptor a = testing::RandomDescriptor(rng);
    const Descriptor b = testing::RandomDescriptor(rng);
    int expected = 0;
    for (size_t i = 0; i < a.size(); ++i) {
      for (int bit = 0; bit < 8; ++bit) expected += ((a[i] ^ b[i]) >> bit) & 1;
    }
    ASSERT_EQ(HammingDistance(a, b), expected);
  }
  std::mt19937_64 rng2(8);
  const Descriptor d = testing::RandomDescriptor(rng2);
  EXPECT_EQ(HammingDistance(d, testing::FlipBits(d, 17, rng2)), 17);
}

TEST(OrbOptions, DefaultsAreThePapers) {
  const OrbOptions o;
  EXPECT_EQ(o.max_features, 500);
  EXPECT_DOUBLE_EQ(o.scale_factor, 1.2);
  EXPECT_EQ(o.num_levels, 8);
  EXPECT_EQ(o.patch_size, 31);
  EXPECT_EQ(o.fast_threshold, 20);
  EXPECT_EQ(o.score, OrbOptions::Score::kFast);
  EXPECT_TRUE(o.Validate().ok());
}

TEST(OrbOptions, RejectsBadValues) {
  auto bad = [](auto mutate) {
    OrbOptions o;
    mutate(o);
    return o.Validate().code();
  };
  EXPECT_EQ(bad([](OrbOptions& o) { o.max_features = 0; }), StatusCode::kInvalidArgument);
  EXPECT_EQ(bad([](OrbOptions& o) { o.scale_factor = 1.0; }), StatusCode::kInvalidArgument);
  EXPECT_EQ(bad([](OrbOptions& o) { o.num_levels = 0; }), StatusCode::kInvalidArgument);
  EXPECT_EQ(bad([](OrbOptions& o) { o.patch_size = 1; }), StatusCode::kInvalidArgument);
  EXPECT_EQ(bad([](OrbOptions& o) { o.fast_threshold = 0; }), StatusCode::kInvalidArgument);
}

/// Random gray blocks: plenty of corners.
Image BlockImage(int width, int height, int channels, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  Image image{width, height, channels, {}};
  image.data.resize(static_cast<size_t>(width) * height * channels);
  constexpr int kBlock = 12;
  std::vector<std::uint8_t> blocks(static_cast<size_t>((width / kBlock + 1) * (height / kBlock + 1)));
  for (auto& b : blocks) b = static_cast<std::uint8_t>(rng() % 256);
  for (int y = 0; y < height; ++y) {
    for (int x = 0; x < width; ++x) {
      const std::uint8_t v = blocks[static_cast<size_t>((y / kBlock) * (width / kBlock + 1) + x / kBlock)];
      for (int c = 0; c < channels; ++c) image.row(y)[x * channels + c] = v;
    }
  }
  return image;
}

TEST(ExtractOrb, FindsFeaturesOnTexture) {
  const Image image = BlockImage(320, 240, 1, 3);
  auto features = ExtractOrb(image);
  ASSERT_TRUE(features.ok()) << features.status().ToString();
  EXPECT_GT(features->size(), 200u);
  EXPECT_LE(features->size(), 500u);
  EXPECT_EQ(features->keypoints.size(), features->descriptors.size());
  EXPECT_TRUE(features->Validate().ok());
  for (const Keypoint& k : features->keypoints) {
    EXPECT_GE(k.x, 0);
    EXPECT_GE(k.y, 0);
    EXPECT_LT(k.x, 320);
    EXPECT_LT(k.y, 240);
    EXPECT_GE(k.octave, 0);
    EXPECT_LT(k.octave, 8);
    EXPECT_GT(k.size, 0);
  }
}

TEST(ExtractOrb, ColourEqualsGrayWhenChannelsAgree) {
  auto gray = ExtractOrb(BlockImage(200, 160, 1, 5));
  auto colour = ExtractOrb(BlockImage(200, 160, 3, 5));
  ASSERT_TRUE(gray.ok());
  ASSERT_TRUE(colour.ok());
  ASSERT_EQ(gray->size(), colour->size());
  for (size_t i = 0; i < gray->size(); ++i) {
    EXPECT_EQ(gray->descriptors[i], colour->descriptors[i]);
    EXPECT_FLOAT_EQ(gray->keypoints[i].x, colour->keypoints[i].x);
  }
}

TEST(ExtractOrb, Deterministic) {
  const Image image = BlockImage(256, 256, 1, 9);
  auto a = ExtractOrb(image);
  auto b = ExtractOrb(image);
  ASSERT_TRUE(a.ok() && b.ok());
  EXPECT_EQ(a->descriptors, b->descriptors);
}

TEST(ExtractOrb, FlatImageGivesNoFeatures) {
  Image flat{100, 100, 1, std::vector<std::uint8_t>(100 * 100, 128)};
  auto features = ExtractOrb(flat);
  ASSERT_TRUE(features.ok());
  EXPECT_TRUE(features->empty());
}

TEST(ExtractOrb, RejectsBadImages) {
  EXPECT_EQ(ExtractOrb(Image{}).status().code(), StatusCode::kInvalidArgument);
  Image two_channels{10, 10, 2, std::vector<std::uint8_t>(200, 0)};
  EXPECT_EQ(ExtractOrb(two_channels).status().code(), StatusCode::kInvalidArgument);
  Image short_buffer{10, 10, 1, std::vector<std::uint8_t>(99, 0)};
  EXPECT_EQ(ExtractOrb(short_buffer).status().code(), StatusCode::kInvalidArgument);
  OrbOptions bad;
  bad.num_levels = 0;
  EXPECT_EQ(ExtractOrb(BlockImage(64, 64, 1, 1), bad).status().code(),
            StatusCode::kInvalidArgument);
}

}  // namespace
}  // namespace vlma
