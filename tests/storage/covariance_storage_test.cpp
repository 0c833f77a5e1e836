// The per-pose covariance of an alignment in the archive (schema version 8): round trip at
// float precision, optional (archives from version 6 stay readable), checked on store and
// load, deleted with its session.
#include <gtest/gtest.h>

#include <cmath>
#include <string>

#include "archive_fixtures.h"
#include "storage/blobs.h"

namespace vlma::storage_test {
namespace {

/// A symmetric positive definite covariance that differs per pose.
Eigen::Matrix<double, 6, 6> MakeCovariance(size_t i) {
  Eigen::Matrix<double, 6, 6> A = Eigen::Matrix<double, 6, 6>::Zero();
  for (int r = 0; r < 6; ++r) {
    for (int c = 0; c < 6; ++c) A(r, c) = 0.01 * std::sin(1.0 + static_cast<double>(i) + 7.0 * r + 3.0 * c);
  }
  return A * A.transpose() + 1e-4 * Eigen::Matrix<double, 6, 6>::Identity();
}

AlignmentRecord WithCovariance(AlignmentRecord a) {
  for (size_t i = 0; i < a.T_asset_session_samples.size(); ++i) a.covariance.push_back(MakeCovariance(i));
  return a;
}

TEST(ArchiveCovariance, RoundTripsAtFloatPrecision) {
  TempDir dir;
  auto archive = OpenOrDie(dir.db());
  ASSERT_NE(archive, nullptr);
  const TwoSessions t = InsertTwoSessions(*archive);
  const AlignmentRecord a = WithCovariance(MakeAlignment(t.target_session, t.root, 1.0, 3));
  ASSERT_FALSE(a.covariance.empty());
  ASSERT_TRUE(archive->StoreAlignment(t.target, a).ok());
  auto loaded = archive->LoadAlignment(t.target);
  ASSERT_TRUE(loaded.ok()) << loaded.status().ToString();
  ASSERT_EQ(loaded->covariance.size(), a.covariance.size());
  for (size_t i = 0; i < a.covariance.size(); ++i) {
    for (int r = 0; r < 6; ++r) {
      for (int c = 0; c < 6; ++c) {
        EXPECT_EQ(loaded->covariance[i](r, c), static_cast<double>(static_cast<float>(a.covariance[i](r, c))))
            << i << " (" << r << ", " << c << ")";
      }
    }
    EXPECT_EQ(loaded->covariance[i], loaded->covariance[i].transpose()) << i;
  }
  EXPECT_TRUE(archive->CheckIntegrity().ok());
  // 8 + 84 bytes per pose.
  RawDb raw(dir.db());
  EXPECT_EQ(raw.Int("SELECT length(covariance) FROM alignments WHERE session_id = " + std::to_string(t.target)),
            static_cast<std::int64_t>(8 + 84 * a.covariance.size()));
}

TEST(ArchiveCovariance, IsOptionalAndCheckedOnStoreAndLoad) {
  TempDir dir;
  auto archive = OpenOrDie(dir.db());
  ASSERT_NE(archive, nullptr);
  const TwoSessions t = InsertTwoSessions(*archive);
  const std::string sid = std::to_string(t.target);
  // None (rigid baselines): stored as NULL, loads empty.
  const AlignmentRecord plain = MakeAlignment(t.target_session, t.root, 1.0, 3);
  ASSERT_TRUE(archive->StoreAlignment(t.target, plain).ok());
  RawDb raw(dir.db());
  EXPECT_EQ(raw.Int("SELECT count(*) FROM alignments WHERE covariance IS NULL AND session_id = " + sid), 1);
  EXPECT_TRUE(archive->LoadAlignment(t.target)->covariance.empty());
  // One per sample or none; finite, symmetric, non-negative variances.
  AlignmentRecord a = WithCovariance(plain);
  a.covariance.pop_back();
  Status s = archive->StoreAlignment(t.target, a);
  EXPECT_EQ(s.code(), StatusCode::kInvalidArgument);
  EXPECT_TRUE(Contains(s, "covariance")) << s.ToString();
  a = WithCovariance(plain);
  a.covariance[1](0, 0) = -1.0;
  EXPECT_TRUE(Contains(archive->StoreAlignment(t.target, a), "covariance[1]"));
  a = WithCovariance(plain);
  a.covariance[2](0, 4) += 1.0;  // not symmetric
  EXPECT_TRUE(Contains(archive->StoreAlignment(t.target, a), "covariance[2]"));
  a = WithCovariance(plain);
  a.covariance[0](5, 5) = std::nan("");
  EXPECT_EQ(archive->StoreAlignment(t.target, a).code(), StatusCode::kInvalidArgument);
  // The refused stores changed nothing.
  EXPECT_TRUE(archive->LoadAlignment(t.target)->covariance.empty());
  // A blob of the wrong count, or truncated, is DATA_LOSS naming it (load and integrity check).
  ASSERT_TRUE(archive->StoreAlignment(t.target, WithCovariance(plain)).ok());
  std::vector<Eigen::Matrix<double, 6, 6>> fewer = WithCovariance(plain).covariance;
  fewer.pop_back();
  raw.SetBlob("UPDATE alignments SET covariance = ? WHERE session_id = " + sid, EncodePoseCovariances(fewer));
  EXPECT_EQ(archive->LoadAlignment(t.target).status().code(), StatusCode::kDataLoss);
  Blob truncated = EncodePoseCovariances(WithCovariance(plain).covariance);
  truncated.resize(truncated.size() - 3);
  raw.SetBlob("UPDATE alignments SET covariance = ? WHERE session_id = " + sid, truncated);
  auto corrupt = archive->LoadAlignment(t.target);
  EXPECT_EQ(corrupt.status().code(), StatusCode::kDataLoss);
  EXPECT_TRUE(Contains(corrupt.status(), "pose covariance")) << corrupt.status().ToString();
  auto report = archive->Check(CheckDepth::kFull);
  ASSERT_TRUE(report.ok()) << report.status().ToString();
  EXPECT_FALSE(report->ok());
  bool named = false;
  for (const std::string& p : report->problems) named = named || p.find("pose covariance") != std::string::npos;
  EXPECT_TRUE(named) << "the full check names the damaged covariance blob";
}

TEST(ArchiveCovariance, DecodeRejectsNegativeVariancesAndBadMagic) {
  std::vector<Eigen::Matrix<double, 6, 6>> c = {MakeCovariance(0)};
  Blob b = EncodePoseCovariances(c);
  ASSERT_TRUE(DecodePoseCovariances(b).ok());
  Blob bad_magic = b;
  bad_magic[0] = 'X';
  EXPECT_EQ(DecodePoseCovariances(bad_magic).status().code(), StatusCode::kDataLoss);
  c[0](0, 0) = -1.0;
  EXPECT_EQ(DecodePoseCovariances(EncodePoseCovariances(c)).status().code(), StatusCode::kDataLoss);
}

TEST(ArchiveCovariance, DeletedWithItsSession) {
  TempDir dir;
  auto archive = OpenOrDie(dir.db());
  ASSERT_NE(archive, nullptr);
  const TwoSessions t = InsertTwoSessions(*archive);
  ASSERT_TRUE(archive->StoreAlignment(t.target, WithCovariance(MakeAlignment(t.target_session, t.root, 1.0, 3))).ok());
  RawDb raw(dir.db());
  EXPECT_EQ(raw.Int("SELECT count(*) FROM alignments WHERE covariance IS NOT NULL"), 1);
  ASSERT_TRUE(archive->DeleteSession(t.target).ok());
  EXPECT_EQ(raw.Int("SELECT count(*) FROM alignments WHERE covariance IS NOT NULL"), 0);
  EXPECT_EQ(raw.Int("SELECT count(*) FROM alignments WHERE session_id = " + std::to_string(t.target)), 0);
}

TEST(ArchiveCovariance, Version6ArchivesStayReadableAndMigrate) {
  TempDir dir;
  std::int64_t target = 0;
  AlignmentRecord a;
  {
    ArchiveOptions v6;
    v6.testing_schema_version = 6;
    auto archive = OpenOrDie(dir.db(), v6);
    ASSERT_NE(archive, nullptr);
    EXPECT_EQ(archive->SchemaVersion(), 6);
    const TwoSessions t = InsertTwoSessions(*archive);
    target = t.target;
    // A version-6 archive neither stores nor loads covariances (it has no column).
    a = WithCovariance(MakeAlignment(t.target_session, t.root, 1.0, 3));
    ASSERT_TRUE(archive->StoreAlignment(t.target, a).ok());
    auto loaded = archive->LoadAlignment(t.target);
    ASSERT_TRUE(loaded.ok()) << loaded.status().ToString();
    EXPECT_TRUE(loaded->covariance.empty());
    EXPECT_EQ(loaded->support.size(), a.support.size());
  }
  {
    RawDb raw(dir.db());
    EXPECT_EQ(raw.Int("PRAGMA user_version"), 6);
    EXPECT_EQ(raw.Int("SELECT count(*) FROM pragma_table_info('alignments') WHERE name = 'covariance'"), 0);
  }
  auto archive = OpenOrDie(dir.db());
  ASSERT_NE(archive, nullptr);
  EXPECT_EQ(archive->SchemaVersion(), Archive::LatestSchemaVersion());
  EXPECT_GE(Archive::LatestSchemaVersion(), 8);
  // The old alignment is intact, without covariance; a new one stores it.
  auto old = archive->LoadAlignment(target);
  ASSERT_TRUE(old.ok()) << old.status().ToString();
  EXPECT_TRUE(old->covariance.empty());
  EXPECT_EQ(old->T_asset_session_samples.size(), a.T_asset_session_samples.size());
  EXPECT_EQ(old->support.size(), a.support.size());
  EXPECT_TRUE(archive->CheckIntegrity().ok());
  ASSERT_TRUE(archive->StoreAlignment(target, a).ok());
  EXPECT_EQ(archive->LoadAlignment(target)->covariance.size(), a.covariance.size());
}

}  // namespace
}  // namespace vlma::storage_test
