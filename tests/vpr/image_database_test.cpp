#include "align/image_database.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <random>
#include <thread>

#include "test_util.h"

namespace vlma {
namespace {

/// Images over 200 "places": each image draws 150 noisy descriptors from 30 of 200 centres.
struct Fixture {
  Vocabulary vocabulary;
  std::vector<BowVector> bows;
};

const Fixture& Get() {
  static const Fixture fixture = [] {
    std::mt19937_64 rng(21);
    std::vector<Descriptor> centres;
    for (int i = 0; i < 200; ++i) centres.push_back(testing::RandomDescriptor(rng));
    std::vector<std::vector<Descriptor>> images(80);
    for (auto& image : images) {
      const size_t first = rng() % 170;
      for (int k = 0; k < 150; ++k) {
        const Descriptor& c = centres[first + rng() % 30];
        image.push_back(testing::FlipBits(c, static_cast<int>(rng() % 30), rng));
      }
    }
    Fixture f;
    auto v = Vocabulary::Train(images);
    EXPECT_TRUE(v.ok());
    f.vocabulary = std::move(v).value();
    for (const auto& image : images) f.bows.push_back(f.vocabulary.Transform(image));
    return f;
  }();
  return fixture;
}

ImageDatabase MakeDatabase() {
  const Fixture& f = Get();
  ImageDatabase db(f.vocabulary.num_words());
  for (size_t i = 0; i < f.bows.size(); ++i) {
    EXPECT_TRUE(db.Add(PackEntryId(7, static_cast<std::uint32_t>(i)), f.bows[i]).ok());
  }
  return db;
}

TEST(EntryId, PacksSessionAndKeyframe) {
  const EntryId id = PackEntryId(0xABCD1234u, 0x00FF00FFu);
  EXPECT_EQ(EntrySession(id), 0xABCD1234u);
  EXPECT_EQ(EntryKeyframe(id), 0x00FF00FFu);
}

TEST(ImageDatabase, QueryEqualsBruteForceScores) {
  const Fixture& f = Get();
  const ImageDatabase db = MakeDatabase();
  ASSERT_EQ(db.size(), f.bows.size());
  for (size_t q = 0; q < f.bows.size(); q += 7) {
    QueryStats stats;
    const auto results = db.Query(f.bows[q], 0, {}, &stats);
    // Brute force over every entry: only those with a positive score share words.
    std::vector<QueryResult> expected;
    for (size_t e = 0; e < f.bows.size(); ++e) {
      const double s = Vocabulary::Score(f.bows[q], f.bows[e]);
      if (s > 0) expected.push_back({PackEntryId(7, static_cast<std::uint32_t>(e)), s});
    }
    std::sort(expected.begin(), expected.end(), [](const QueryResult& a, const QueryResult& b) {
      return a.score != b.score ? a.score > b.score : a.id < b.id;
    });
    ASSERT_EQ(results.size(), expected.size());
    for (size_t i = 0; i < results.size(); ++i) {
      EXPECT_EQ(results[i].id, expected[i].id);
      EXPECT_EQ(results[i].score, expected[i].score);  // same summation order: exact
    }
    EXPECT_EQ(stats.entries_scored, results.size());
    EXPECT_GT(stats.postings_visited, 0u);
  }
}

TEST(ImageDatabase, IdenticalImageRanksFirstWithScoreOne) {
  const Fixture& f = Get();
  const ImageDatabase db = MakeDatabase();
  for (size_t q = 0; q < f.bows.size(); ++q) {
    const auto results = db.Query(f.bows[q], 3);
    ASSERT_FALSE(results.empty());
    EXPECT_LE(results.size(), 3u);
    EXPECT_EQ(results[0].id, PackEntryId(7, static_cast<std::uint32_t>(q)));
    EXPECT_NEAR(results[0].score, 1.0, 1e-12);
    for (size_t i = 1; i < results.size(); ++i) EXPECT_GE(results[i - 1].score, results[i].score);
  }
}

TEST(ImageDatabase, FilterAndSparseVisits) {
  const Fixture& f = Get();
  const ImageDatabase db = MakeDatabase();
  const EntryId self = PackEntryId(7, 4);
  const auto results = db.Query(f.bows[4], 5, [&](EntryId id) { return id != self; });
  for (const auto& r : results) EXPECT_NE(r.id, self);
  // A one-word query touches only that word's postings.
  const BowVector single = {f.bows[4].front()};
  QueryStats stats;
  const auto sparse = db.Query(single, 0, {}, &stats);
  EXPECT_EQ(stats.postings_visited, sparse.size());
  EXPECT_LT(sparse.size(), db.size());
  EXPECT_TRUE(db.Query({}, 10).empty());
}

// Query cost on a larger database (random sparse vectors, 150 of 729 words each).
TEST(ImageDatabase, TenThousandEntries) {
  constexpr size_t kWords = 729;
  constexpr size_t kEntries = 10000;
  std::mt19937_64 rng(5);
  auto random_bow = [&] {
    std::vector<WordId> words;
    while (words.size() < 150) {
      const auto w = static_cast<WordId>(rng() % kWords);
      if (std::find(words.begin(), words.end(), w) == words.end()) words.push_back(w);
    }
    std::sort(words.begin(), words.end());
    BowVector bow;
    double total = 0;
    for (WordId w : words) {
      const double x = 0.1 + static_cast<double>(rng() % 1000) / 1000.0;
      bow.emplace_back(w, x);
      total += x;
    }
    for (auto& e : bow) e.second /= total;
    return bow;
  };
  ImageDatabase db(kWords);
  std::vector<BowVector> stored;
  for (size_t i = 0; i < kEntries; ++i) {
    stored.push_back(random_bow());
    ASSERT_TRUE(db.Add(i, stored.back()).ok());
  }
  double total_ms = 0;
  constexpr int kQueries = 20;
  for (int q = 0; q < kQueries; ++q) {
    QueryStats stats;
    const size_t target = rng() % kEntries;
    const auto results = db.Query(stored[target], 5, {}, &stats);
    ASSERT_FALSE(results.empty());
    EXPECT_EQ(results[0].id, target);
    EXPECT_NEAR(results[0].score, 1.0, 1e-12);
    total_ms += stats.time_ms;
  }
  std::printf("[database] %zu entries x 150 words: %.3f ms per query (top 5)\n", kEntries,
              total_ms / kQueries);
}

TEST(ImageDatabase, AddValidates) {
  ImageDatabase db(10);
  EXPECT_TRUE(db.Add(1, {{2, 0.5}, {5, 0.5}}).ok());
  EXPECT_EQ(db.Add(1, {{3, 1.0}}).code(), StatusCode::kAlreadyExists);
  EXPECT_EQ(db.Add(2, {{10, 1.0}}).code(), StatusCode::kInvalidArgument);        // word range
  EXPECT_EQ(db.Add(3, {{5, 0.5}, {2, 0.5}}).code(), StatusCode::kInvalidArgument);  // unsorted
  EXPECT_EQ(db.Add(4, {{2, 0.5}, {2, 0.5}}).code(), StatusCode::kInvalidArgument);  // repeated
  EXPECT_EQ(db.Add(5, {{2, -1.0}}).code(), StatusCode::kInvalidArgument);         // weight
  EXPECT_TRUE(db.Add(6, {}).ok());
  EXPECT_EQ(db.size(), 2u);
  ASSERT_NE(db.Get(1), nullptr);
  EXPECT_EQ(db.Get(1)->size(), 2u);
  EXPECT_EQ(db.Get(99), nullptr);
  db.Clear();
  EXPECT_EQ(db.size(), 0u);
  EXPECT_TRUE(db.Query({{2, 1.0}}, 0).empty());
}

TEST(ImageDatabase, ConcurrentQueriesAgree) {
  const Fixture& f = Get();
  const ImageDatabase db = MakeDatabase();
  std::vector<std::vector<QueryResult>> serial;
  for (const auto& bow : f.bows) serial.push_back(db.Query(bow, 5));
  std::vector<int> mismatches(4, 0);
  std::vector<std::thread> threads;
  for (int t = 0; t < 4; ++t) {
    threads.emplace_back([&, t] {
      for (size_t i = 0; i < f.bows.size(); ++i) {
        const auto r = db.Query(f.bows[i], 5);
        if (r.size() != serial[i].size() || r.front().id != serial[i].front().id) ++mismatches[t];
      }
    });
  }
  for (auto& th : threads) th.join();
  for (int m : mismatches) EXPECT_EQ(m, 0);
}

}  // namespace
}  // namespace vlma
