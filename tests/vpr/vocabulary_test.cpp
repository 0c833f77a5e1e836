#include "align/vocabulary.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <map>
#include <numeric>
#include <random>

#include "test_util.h"

namespace vlma {
namespace {

/// 81 random cluster centres; images made of noisy copies (5..25 flipped bits) of a random
/// subset of 20 centres, 6 copies each.
struct ClusteredData {
  std::vector<Descriptor> centres;
  std::vector<std::vector<Descriptor>> images;
  std::vector<std::vector<int>> labels;  ///< centre of each descriptor
};

ClusteredData MakeClusteredData(int num_images, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  ClusteredData data;
  for (int c = 0; c < 81; ++c) data.centres.push_back(testing::RandomDescriptor(rng));
  for (int i = 0; i < num_images; ++i) {
    std::vector<int> order(81);
    std::iota(order.begin(), order.end(), 0);
    std::shuffle(order.begin(), order.end(), rng);
    std::vector<Descriptor> image;
    std::vector<int> labels;
    for (int k = 0; k < 20; ++k) {
      for (int copy = 0; copy < 6; ++copy) {
        image.push_back(testing::FlipBits(data.centres[order[k]], 5 + static_cast<int>(rng() % 21), rng));
        labels.push_back(order[k]);
      }
    }
    data.images.push_back(std::move(image));
    data.labels.push_back(std::move(labels));
  }
  return data;
}

const ClusteredData& Data() {
  static const ClusteredData data = MakeClusteredData(60, 11);
  return data;
}

const Vocabulary& TrainedVocabulary() {
  static const Vocabulary vocabulary = [] {
    auto v = Vocabulary::Train(Data().images);
    EXPECT_TRUE(v.ok()) << v.status().ToString();
    return std::move(v).value();
  }();
  return vocabulary;
}

double Sum(const BowVector& v) {
  double s = 0;
  for (const auto& e : v) s += e.second;
  return s;
}

TEST(VocabularyOptions, DefaultsAndValidation) {
  const VocabularyOptions o;
  EXPECT_EQ(o.branching, 9);
  EXPECT_EQ(o.depth, 3);
  EXPECT_TRUE(o.Validate().ok());
  VocabularyOptions bad;
  bad.branching = 1;
  EXPECT_EQ(bad.Validate().code(), StatusCode::kInvalidArgument);
  bad = {};
  bad.depth = 0;
  EXPECT_EQ(bad.Validate().code(), StatusCode::kInvalidArgument);
  bad = {};
  bad.branching = 64;
  bad.depth = 5;  // 2^30 words
  EXPECT_EQ(bad.Validate().code(), StatusCode::kInvalidArgument);
}

TEST(Vocabulary, TrainRejectsDegenerateInput) {
  EXPECT_EQ(Vocabulary::Train({}).status().code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(Vocabulary::Train({{Descriptor{}}}).status().code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(Vocabulary::Train({{}, {}}).status().code(), StatusCode::kInvalidArgument);
}

TEST(Vocabulary, ShapeAndWeights) {
  const Vocabulary& v = TrainedVocabulary();
  EXPECT_GT(v.num_words(), 81u);
  EXPECT_LE(v.num_words(), 729u);
  EXPECT_EQ(v.info().num_training_images, 60u);
  EXPECT_EQ(v.info().num_training_descriptors, 60u * 120u);
  for (WordId w = 0; w < v.num_words(); ++w) {
    EXPECT_GE(v.idf(w), 0.0);
    EXPECT_LE(v.idf(w), std::log(60.0) + 1e-12);
  }
}

TEST(Vocabulary, NoisyCopiesOfOneCentreShareAWord) {
  const Vocabulary& v = TrainedVocabulary();
  std::mt19937_64 rng(99);
  size_t in_modal_word = 0;
  size_t total = 0;
  std::vector<WordId> modal_words;
  for (const Descriptor& centre : Data().centres) {
    std::map<WordId, int> counts;
    constexpr int kCopies = 50;
    for (int i = 0; i < kCopies; ++i) {
      ++counts[v.Quantize(testing::FlipBits(centre, 5 + static_cast<int>(rng() % 21), rng))];
    }
    const auto modal = std::max_element(counts.begin(), counts.end(),
                                        [](auto& a, auto& b) { return a.second < b.second; });
    in_modal_word += static_cast<size_t>(modal->second);
    total += kCopies;
    modal_words.push_back(modal->first);
  }
  const double fraction = static_cast<double>(in_modal_word) / static_cast<double>(total);
  std::sort(modal_words.begin(), modal_words.end());
  const auto distinct = std::unique(modal_words.begin(), modal_words.end()) - modal_words.begin();
  std::printf("[vocabulary] %zu words; copies in their centre's modal word: %.3f; distinct modal "
              "words for 81 centres: %td\n", v.num_words(), fraction, distinct);
  EXPECT_GE(fraction, 0.85);
  EXPECT_GE(distinct, 75);  // different centres mostly get different words
}

TEST(Vocabulary, DeterministicForASeed) {
  VocabularyOptions options;
  options.seed = 5;
  auto a = Vocabulary::Train(Data().images, options);
  auto b = Vocabulary::Train(Data().images, options);
  ASSERT_TRUE(a.ok() && b.ok());
  EXPECT_EQ(a->Serialize(), b->Serialize());
  EXPECT_EQ(a->fingerprint(), b->fingerprint());
  options.seed = 6;
  auto c = Vocabulary::Train(Data().images, options);
  ASSERT_TRUE(c.ok());
  EXPECT_NE(a->fingerprint(), c->fingerprint());
}

TEST(Vocabulary, TransformIsL1NormalisedAndSorted) {
  const Vocabulary& v = TrainedVocabulary();
  const BowVector bow = v.Transform(Data().images[0]);
  ASSERT_FALSE(bow.empty());
  EXPECT_NEAR(Sum(bow), 1.0, 1e-12);
  for (size_t i = 1; i < bow.size(); ++i) EXPECT_LT(bow[i - 1].first, bow[i].first);
  for (const auto& [word, weight] : bow) {
    EXPECT_LT(word, v.num_words());
    EXPECT_GT(weight, 0.0);
  }
  EXPECT_TRUE(v.Transform({}).empty());
  EXPECT_TRUE(Vocabulary().Transform(Data().images[0]).empty());
}

TEST(Vocabulary, DirectIndexCoversEveryFeatureOnce) {
  const Vocabulary& v = TrainedVocabulary();
  const auto& descriptors = Data().images[3];
  for (int level = 1; level <= 3; ++level) {
    DirectIndex direct;
    const BowVector bow = v.Transform(descriptors, level, &direct);
    EXPECT_EQ(bow, v.Transform(descriptors));
    std::vector<std::uint32_t> all;
    for (size_t i = 0; i < direct.size(); ++i) {
      if (i > 0) {
        EXPECT_LT(direct[i - 1].first, direct[i].first);
      }
      EXPECT_TRUE(std::is_sorted(direct[i].second.begin(), direct[i].second.end()));
      all.insert(all.end(), direct[i].second.begin(), direct[i].second.end());
    }
    std::sort(all.begin(), all.end());
    ASSERT_EQ(all.size(), descriptors.size());
    for (size_t i = 0; i < all.size(); ++i) EXPECT_EQ(all[i], i);
    if (level == 1) {
      EXPECT_LE(direct.size(), 9u);
    }
  }
}

TEST(Vocabulary, ScoreProperties) {
  const Vocabulary& v = TrainedVocabulary();
  const BowVector a = v.Transform(Data().images[0]);
  const BowVector b = v.Transform(Data().images[1]);
  EXPECT_NEAR(Vocabulary::Score(a, a), 1.0, 1e-12);
  const double ab = Vocabulary::Score(a, b);
  EXPECT_DOUBLE_EQ(ab, Vocabulary::Score(b, a));
  EXPECT_GE(ab, 0.0);
  EXPECT_LT(ab, 1.0);
  // Equals 1 - 0.5 |a - b|_1 computed densely.
  std::vector<double> da(v.num_words(), 0.0);
  std::vector<double> db(v.num_words(), 0.0);
  for (const auto& [w, x] : a) da[w] = x;
  for (const auto& [w, x] : b) db[w] = x;
  double l1 = 0;
  for (size_t w = 0; w < da.size(); ++w) l1 += std::abs(da[w] - db[w]);
  EXPECT_NEAR(ab, 1.0 - 0.5 * l1, 1e-12);
  // Disjoint vectors score 0, empty scores 0.
  EXPECT_EQ(Vocabulary::Score({{1, 1.0}}, {{2, 1.0}}), 0.0);
  EXPECT_EQ(Vocabulary::Score({}, a), 0.0);
}

TEST(Vocabulary, SerializeRoundTripGivesIdenticalTransforms) {
  const Vocabulary& v = TrainedVocabulary();
  const std::vector<std::uint8_t> bytes = v.Serialize();
  auto loaded = Vocabulary::Deserialize(bytes);
  ASSERT_TRUE(loaded.ok()) << loaded.status().ToString();
  EXPECT_EQ(loaded->num_words(), v.num_words());
  EXPECT_EQ(loaded->num_nodes(), v.num_nodes());
  EXPECT_EQ(loaded->fingerprint(), v.fingerprint());
  EXPECT_EQ(loaded->info().seed, v.info().seed);
  EXPECT_EQ(loaded->Serialize(), bytes);
  for (const auto& image : Data().images) {
    ASSERT_EQ(loaded->Transform(image), v.Transform(image));  // bit-identical weights
  }
  std::printf("[vocabulary] serialised size %zu bytes for %zu nodes\n", bytes.size(), v.num_nodes());
}

// CRC-32 (IEEE) written independently, to forge checksum-correct but malformed files.
std::uint32_t TestCrc32(const std::vector<std::uint8_t>& bytes, size_t length) {
  std::uint32_t c = 0xFFFFFFFFu;
  for (size_t i = 0; i < length; ++i) {
    c ^= bytes[i];
    for (int k = 0; k < 8; ++k) c = (c & 1u) ? 0xEDB88320u ^ (c >> 1) : c >> 1;
  }
  return c ^ 0xFFFFFFFFu;
}

void FixChecksum(std::vector<std::uint8_t>& bytes) {
  const std::uint32_t crc = TestCrc32(bytes, bytes.size() - 4);
  for (int i = 0; i < 4; ++i) bytes[bytes.size() - 4 + i] = static_cast<std::uint8_t>(crc >> (8 * i));
}

void PutU32(std::vector<std::uint8_t>& bytes, size_t offset, std::uint32_t value) {
  for (int i = 0; i < 4; ++i) bytes[offset + i] = static_cast<std::uint8_t>(value >> (8 * i));
}

TEST(Vocabulary, CorruptOrTruncatedBytesGiveDataLoss) {
  const std::vector<std::uint8_t> good = TrainedVocabulary().Serialize();
  auto code = [](const std::vector<std::uint8_t>& bytes) {
    return Vocabulary::Deserialize(bytes).status().code();
  };
  ASSERT_EQ(code(good), StatusCode::kOk);
  EXPECT_EQ(code({}), StatusCode::kDataLoss);
  for (size_t length : {size_t{1}, size_t{8}, size_t{20}, size_t{51}, good.size() / 2, good.size() - 1}) {
    EXPECT_EQ(code(std::vector<std::uint8_t>(good.begin(), good.begin() + length)),
              StatusCode::kDataLoss) << "length " << length;
  }
  std::vector<std::uint8_t> trailing = good;
  trailing.push_back(0);
  EXPECT_EQ(code(trailing), StatusCode::kDataLoss);

  std::vector<std::uint8_t> magic = good;
  magic[0] = 'X';
  EXPECT_EQ(code(magic), StatusCode::kDataLoss);
  std::vector<std::uint8_t> version = good;
  PutU32(version, 8, 99);
  FixChecksum(version);
  EXPECT_EQ(code(version), StatusCode::kDataLoss);

  // Every single-byte corruption is caught (by the checksum or earlier checks).
  std::mt19937_64 rng(3);
  for (int trial = 0; trial < 300; ++trial) {
    std::vector<std::uint8_t> bad = good;
    const size_t at = rng() % bad.size();
    bad[at] = static_cast<std::uint8_t>(bad[at] ^ (1u + rng() % 255));
    ASSERT_EQ(code(bad), StatusCode::kDataLoss) << "byte " << at;
  }
}

TEST(Vocabulary, ChecksumCorrectButMalformedTreesAreRejected) {
  const std::vector<std::uint8_t> good = TrainedVocabulary().Serialize();
  constexpr size_t kHeader = 48;
  constexpr size_t kNode = 44;
  auto code = [](std::vector<std::uint8_t> bytes) {
    FixChecksum(bytes);
    return Vocabulary::Deserialize(bytes).status().code();
  };
  ASSERT_EQ(code(good), StatusCode::kOk);  // layout assumptions hold
  // Root's first child pointing at the root itself (a cycle).
  std::vector<std::uint8_t> cycle = good;
  PutU32(cycle, kHeader + 32, 0);
  EXPECT_EQ(code(cycle), StatusCode::kDataLoss);
  // Root's children running past the node array.
  std::vector<std::uint8_t> range = good;
  PutU32(range, kHeader + 36, 64);
  EXPECT_EQ(code(range), StatusCode::kDataLoss);
  // A leaf claiming a word beyond the word table.
  const Vocabulary& v = TrainedVocabulary();
  std::vector<std::uint8_t> word = good;
  const size_t last_node = v.num_nodes() - 1;  // the last node is always a leaf
  PutU32(word, kHeader + last_node * kNode + 40, 1u << 30);
  EXPECT_EQ(code(word), StatusCode::kDataLoss);
  // Absurd branching in the header.
  std::vector<std::uint8_t> branching = good;
  PutU32(branching, 12, 1000);
  EXPECT_EQ(code(branching), StatusCode::kDataLoss);
  // Random garbage with a valid magic, version and checksum.
  std::mt19937_64 rng(4);
  for (int trial = 0; trial < 100; ++trial) {
    std::vector<std::uint8_t> garbage = good;
    for (size_t i = kHeader; i < garbage.size() - 4; ++i) {
      if (rng() % 50 == 0) garbage[i] = static_cast<std::uint8_t>(rng());
    }
    const StatusCode c = code(garbage);
    EXPECT_TRUE(c == StatusCode::kDataLoss || c == StatusCode::kOk);  // and no crash
  }
}

}  // namespace
}  // namespace vlma
