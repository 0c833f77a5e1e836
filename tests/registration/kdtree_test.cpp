#include "align/kdtree.h"

#include <algorithm>
#include <cstdint>
#include <random>
#include <thread>
#include <vector>

#include <gtest/gtest.h>

namespace vlma {
namespace {

std::vector<Eigen::Vector3f> RandomPoints(size_t n, std::uint32_t seed, float extent = 10.0f) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> uni(-extent, extent);
  std::vector<Eigen::Vector3f> points(n);
  for (auto& p : points) p = {uni(rng), uni(rng), uni(rng)};
  return points;
}

/// Integer grid: many exactly tied distances, to check the (distance, index) tie-break.
std::vector<Eigen::Vector3f> GridPoints(int side) {
  std::vector<Eigen::Vector3f> points;
  for (int x = 0; x < side; ++x)
    for (int y = 0; y < side; ++y)
      for (int z = 0; z < side; ++z) points.emplace_back(float(x), float(y), float(z));
  return points;
}

float Dist2(const Eigen::Vector3f& a, const Eigen::Vector3f& b) {
  const float dx = a.x() - b.x(), dy = a.y() - b.y(), dz = a.z() - b.z();
  return dx * dx + dy * dy + dz * dz;
}

bool ByDistanceThenIndex(const Neighbor& a, const Neighbor& b) {
  return a.squared_distance < b.squared_distance ||
         (a.squared_distance == b.squared_distance && a.index < b.index);
}

std::vector<Neighbor> BruteAll(const std::vector<Eigen::Vector3f>& points,
                               const Eigen::Vector3f& q) {
  std::vector<Neighbor> all(points.size());
  for (size_t i = 0; i < points.size(); ++i) {
    all[i] = {static_cast<std::uint32_t>(i), Dist2(points[i], q)};
  }
  std::sort(all.begin(), all.end(), ByDistanceThenIndex);
  return all;
}

std::vector<Neighbor> BruteKnn(const std::vector<Eigen::Vector3f>& points,
                               const Eigen::Vector3f& q, size_t k, float max_sq) {
  std::vector<Neighbor> all = BruteAll(points, q);
  std::vector<Neighbor> out;
  for (const Neighbor& n : all) {
    if (out.size() == k || n.squared_distance > max_sq) break;
    out.push_back(n);
  }
  return out;
}

std::vector<Neighbor> BruteRadius(const std::vector<Eigen::Vector3f>& points,
                                  const Eigen::Vector3f& q, float radius) {
  std::vector<Neighbor> out;
  for (const Neighbor& n : BruteAll(points, q)) {
    if (n.squared_distance <= radius * radius) out.push_back(n);
  }
  return out;
}

std::vector<Eigen::Vector3f> Queries(const std::vector<Eigen::Vector3f>& points, size_t n,
                                     std::uint32_t seed, float extent) {
  // Half random (some outside the cloud's bounds), half on the cloud's own points.
  std::vector<Eigen::Vector3f> queries = RandomPoints(n / 2, seed, extent * 1.3f);
  for (size_t i = 0; i < n - n / 2; ++i) queries.push_back(points[(i * 7919) % points.size()]);
  return queries;
}

TEST(KdTree, EmptyTreeFindsNothing) {
  const KdTree tree;
  EXPECT_TRUE(tree.empty());
  EXPECT_TRUE(tree.KnnSearch(Eigen::Vector3f::Zero(), 5).empty());
  std::uint32_t index = 0;
  EXPECT_FALSE(tree.NearestSearch(Eigen::Vector3f::Zero(), &index, nullptr));
  std::vector<Neighbor> out{{1, 2.0f}};
  tree.RadiusSearch(Eigen::Vector3f::Zero(), 100.0f, &out);
  EXPECT_TRUE(out.empty());
}

TEST(KdTree, KeepsPointsInConstructorOrder) {
  const auto points = RandomPoints(1000, 3);
  const KdTree tree(points, 8);
  ASSERT_EQ(tree.size(), points.size());
  EXPECT_EQ(tree.points(), points);
  std::vector<std::uint32_t> order = tree.leaf_order();
  std::sort(order.begin(), order.end());
  for (size_t i = 0; i < order.size(); ++i) ASSERT_EQ(order[i], i);
}

TEST(KdTree, KnnMatchesBruteForceExactly) {
  for (const int leaf_size : {1, 4, 12, 64}) {
    const auto points = RandomPoints(3000, 11);
    const KdTree tree(points, leaf_size);
    for (const size_t k : {size_t{1}, size_t{5}, size_t{20}, size_t{100}, size_t{5000}}) {
      for (const auto& q : Queries(points, 60, 17, 10.0f)) {
        const auto expected = BruteKnn(points, q, k, std::numeric_limits<float>::infinity());
        ASSERT_EQ(tree.KnnSearch(q, k), expected) << "leaf " << leaf_size << " k " << k;
      }
    }
  }
}

TEST(KdTree, KnnWithMaxDistanceMatchesBruteForce) {
  const auto points = RandomPoints(2000, 5);
  const KdTree tree(points);
  for (const auto& q : Queries(points, 100, 23, 10.0f)) {
    const auto expected = BruteKnn(points, q, 10, 2.5f);
    ASSERT_EQ(tree.KnnSearch(q, 10, 2.5f), expected);
    std::uint32_t index = 0;
    float d2 = 0.0f;
    const bool found = tree.NearestSearch(q, &index, &d2, 2.5f);
    ASSERT_EQ(found, !expected.empty());
    if (found) {
      EXPECT_EQ(index, expected[0].index);
      EXPECT_EQ(d2, expected[0].squared_distance);
    }
  }
}

TEST(KdTree, TiesAreBrokenBySmallerIndex) {
  const auto points = GridPoints(9);
  const KdTree tree(points, 4);
  for (const auto& q : Queries(points, 80, 31, 4.0f)) {
    ASSERT_EQ(tree.KnnSearch(q, 27), BruteKnn(points, q, 27, std::numeric_limits<float>::infinity()));
    std::vector<Neighbor> out;
    tree.RadiusSearch(q, 1.5f, &out);
    ASSERT_EQ(out, BruteRadius(points, q, 1.5f));
  }
  // Identical points: all in one leaf, still exact.
  const std::vector<Eigen::Vector3f> same(50, Eigen::Vector3f(1, 2, 3));
  const KdTree flat(same, 4);
  const auto knn = flat.KnnSearch(Eigen::Vector3f(1, 2, 3), 5);
  ASSERT_EQ(knn.size(), 5u);
  for (std::uint32_t i = 0; i < 5; ++i) EXPECT_EQ(knn[i].index, i);
}

TEST(KdTree, RadiusMatchesBruteForceExactly) {
  const auto points = RandomPoints(3000, 13);
  const KdTree tree(points);
  std::vector<Neighbor> out;
  for (const float radius : {0.0f, 0.5f, 2.0f, 6.0f, 40.0f}) {
    for (const auto& q : Queries(points, 60, 29, 10.0f)) {
      tree.RadiusSearch(q, radius, &out);
      ASSERT_EQ(out, BruteRadius(points, q, radius)) << "radius " << radius;
    }
  }
  tree.RadiusSearch(points[0], -1.0f, &out);
  EXPECT_TRUE(out.empty());
}

TEST(KdTree, RawKnnInterfaceWritesSortedArrays) {
  const auto points = RandomPoints(500, 41);
  const KdTree tree(points);
  std::vector<std::uint32_t> indices(8);
  std::vector<float> d2(8);
  const Eigen::Vector3f q(0.5f, -0.25f, 1.0f);
  ASSERT_EQ(tree.KnnSearch(q, 8, indices.data(), d2.data()), 8u);
  const auto expected = BruteKnn(points, q, 8, std::numeric_limits<float>::infinity());
  for (size_t i = 0; i < 8; ++i) {
    EXPECT_EQ(indices[i], expected[i].index);
    EXPECT_EQ(d2[i], expected[i].squared_distance);
  }
  // Indices only.
  ASSERT_EQ(tree.KnnSearch(q, 3, indices.data(), nullptr), 3u);
  EXPECT_EQ(indices[0], expected[0].index);
  EXPECT_EQ(tree.KnnSearch(q, 0, indices.data(), d2.data()), 0u);
}

TEST(KdTree, ConcurrentQueriesAgree) {
  const auto points = RandomPoints(20000, 43);
  const KdTree tree(points);
  const auto queries = Queries(points, 400, 47, 10.0f);
  std::vector<std::vector<Neighbor>> serial;
  for (const auto& q : queries) serial.push_back(tree.KnnSearch(q, 15));
  std::vector<std::vector<std::vector<Neighbor>>> results(4);
  std::vector<std::thread> threads;
  for (size_t t = 0; t < results.size(); ++t) {
    threads.emplace_back([&, t] {
      for (const auto& q : queries) results[t].push_back(tree.KnnSearch(q, 15));
    });
  }
  for (auto& th : threads) th.join();
  for (const auto& r : results) EXPECT_EQ(r, serial);
}

}  // namespace
}  // namespace vlma
