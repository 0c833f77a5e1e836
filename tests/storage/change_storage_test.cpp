// Tests of the archive's change reports: store / list / filter / get round trips, the change
// map codec, validation before any write, atomicity, replacement, and the delete policy
// (the target's reports go with it; a reference is refused unless forced).
#include <gtest/gtest.h>

#include <cmath>

#include "storage/archive.h"
#include "storage/change_blobs.h"
#include "tests/storage/archive_fixtures.h"

namespace vlma::storage_test {
namespace {

changes::Change MakeChange(int id, changes::ChangeKind kind, const Eigen::Vector3d& c, double half, double depth) {
  changes::Change x;
  x.id = id;
  x.kind = kind;
  x.center = x.from_center = c;
  x.box = Eigen::AlignedBox3d(c - Eigen::Vector3d::Constant(half), c + Eigen::Vector3d::Constant(half));
  x.area_m2 = 4 * half * half;
  x.volume_m3 = x.area_m2 * depth;
  x.magnitude_m = x.max_magnitude_m = x.median_magnitude_m = depth;
  x.mean_distance_m = kind == changes::ChangeKind::kLoss ? -depth : depth;
  x.mean_lod_m = 0.004;
  x.confidence = 0.99;
  x.cores = 20;
  x.reference_time = 1000 + id;
  x.target_time = 2000 + id;
  return x;
}

NewChangeReport MakeReport(std::int64_t reference, size_t points = 500) {
  NewChangeReport r;
  r.reference_session_id = reference;
  r.job_id = 7;
  r.report.changes = {MakeChange(0, changes::ChangeKind::kLoss, {1, 2, 1.4}, 0.3, 0.05),
                      MakeChange(1, changes::ChangeKind::kGain, {5, 0, 0.5}, 0.2, 0.3),
                      MakeChange(2, changes::ChangeKind::kLoss, {20, 0, 1}, 0.05, 0.01)};
  r.report.measured_cores = points;
  r.report.median_lod_m = 0.004;
  r.report.total_ms = 1234;
  for (size_t i = 0; i < points; ++i) {
    changes::CorePoint c;
    c.position = Eigen::Vector3f(0.08f * static_cast<float>(i), 1.0f, 0.5f);
    c.normal = Eigen::Vector3f(0.6f, 0.0f, 0.8f);
    c.distance = 0.001f * static_cast<float>(i % 50);
    c.lod = 0.004f;
    c.open = i % 97 == 0;
    if (c.open) c.distance = c.lod = NAN;
    c.significant = i % 10 == 0;
    c.change_id = i % 10 == 0 ? static_cast<std::int32_t>(i % 3) : -1;
    r.report.cores.push_back(c);
  }
  r.thumbnails.resize(3);
  r.thumbnails[0].before_jpeg = {0xFF, 0xD8, 1, 2, 3};
  r.thumbnails[0].after_jpeg = {0xFF, 0xD8, 4, 5};
  return r;
}

TEST(ChangeMapBlob, RoundTripsAndRefusesDamage) {
  const NewChangeReport r = MakeReport(1, 2000);
  const auto blob = EncodeChangeMap(r.report.cores);
  EXPECT_LT(blob.size(), 28u * 2000u);
  auto back = DecodeChangeMap(blob);
  ASSERT_TRUE(back.ok()) << back.status().ToString();
  ASSERT_EQ(back->size(), 2000u);
  for (size_t i = 0; i < back->size(); ++i) {
    const auto &a = r.report.cores[i], &b = (*back)[i];
    EXPECT_EQ(a.position, b.position);
    EXPECT_EQ(a.change_id, b.change_id);
    EXPECT_EQ(a.open, b.open);
    EXPECT_EQ(a.significant, b.significant);
    if (a.open) {
      EXPECT_TRUE(std::isnan(b.distance));
    } else {
      EXPECT_EQ(a.distance, b.distance);
    }
    EXPECT_GT(a.normal.dot(b.normal), std::cos(1.0 * M_PI / 180));
  }
  auto cut = blob;
  cut.resize(cut.size() - 3);
  EXPECT_EQ(DecodeChangeMap(cut).status().code(), StatusCode::kDataLoss);
  auto bad = blob;
  bad[0] = 'X';
  EXPECT_EQ(DecodeChangeMap(bad).status().code(), StatusCode::kDataLoss);
  auto flipped = blob;
  flipped[20] ^= 0xFF;
  EXPECT_EQ(DecodeChangeMap(flipped).status().code(), StatusCode::kDataLoss);
  EXPECT_EQ(DecodeChangeMap(std::vector<std::uint8_t>{1, 2}).status().code(), StatusCode::kDataLoss);
  auto empty = DecodeChangeMap(EncodeChangeMap({}));
  ASSERT_TRUE(empty.ok());
  EXPECT_TRUE(empty->empty());
}

TEST(ChangeReports, StoreListFilterGetAndReplace) {
  TempDir dir;
  auto archive = OpenOrDie(dir.db());
  const TwoSessions t = InsertTwoSessions(*archive);
  auto id = archive->StoreChangeReport(t.target, MakeReport(t.root));
  ASSERT_TRUE(id.ok()) << id.status().ToString();

  auto reports = archive->ListChangeReports(t.asset);
  ASSERT_TRUE(reports.ok()) << reports.status().ToString();
  ASSERT_EQ(reports->size(), 1u);
  EXPECT_EQ((*reports)[0].session_id, t.target);
  EXPECT_EQ((*reports)[0].reference_session_id, t.root);
  EXPECT_EQ((*reports)[0].changes, 3);
  EXPECT_EQ((*reports)[0].map_points, 500);
  EXPECT_EQ((*reports)[0].method, "m3c2");
  EXPECT_EQ((*reports)[0].job_id, 7);
  EXPECT_EQ(archive->FindChangeReport(t.target, t.root)->id, *id);
  EXPECT_EQ(archive->FindChangeReport(t.root, t.target).status().code(), StatusCode::kNotFound);

  ChangeFilter f;
  f.asset_id = t.asset;
  auto all = archive->ListChanges(f);
  ASSERT_TRUE(all.ok()) << all.status().ToString();
  ASSERT_EQ(all->size(), 3u);
  EXPECT_TRUE((*all)[0].thumbnails.before_jpeg.empty());  // lists carry no thumbnails
  EXPECT_NEAR((*all)[0].change.magnitude_m, 0.05, 1e-12);
  EXPECT_EQ((*all)[0].change.reference_time, 1000);
  // Kind, size, region, pair filters and pagination by id.
  f.kind = changes::ChangeKind::kGain;
  EXPECT_EQ(archive->ListChanges(f)->size(), 1u);
  f.kind.reset();
  f.min_area_m2 = 0.1;
  EXPECT_EQ(archive->ListChanges(f)->size(), 2u);
  f.min_area_m2 = 0;
  f.min_magnitude_m = 0.04;
  EXPECT_EQ(archive->ListChanges(f)->size(), 2u);
  f.min_magnitude_m = 0;
  f.region = Eigen::AlignedBox3d(Eigen::Vector3d(0, 0, 0), Eigen::Vector3d(1, 2, 2));  // touches change 0 only
  ASSERT_EQ(archive->ListChanges(f)->size(), 1u);
  EXPECT_EQ(archive->ListChanges(f)->front().change.id, 0);
  f.region.reset();
  f.reference_session_id = t.target;
  EXPECT_TRUE(archive->ListChanges(f)->empty());
  f.reference_session_id = t.root;
  f.session_id = t.target;
  f.limit = 2;
  auto page1 = archive->ListChanges(f);
  ASSERT_EQ(page1->size(), 2u);
  f.after_id = page1->back().id;
  auto page2 = archive->ListChanges(f);
  ASSERT_EQ(page2->size(), 1u);
  EXPECT_GT(page2->front().id, page1->back().id);

  auto one = archive->GetChange((*all)[0].id);
  ASSERT_TRUE(one.ok()) << one.status().ToString();
  EXPECT_EQ(one->thumbnails.before_jpeg, (std::vector<std::uint8_t>{0xFF, 0xD8, 1, 2, 3}));
  EXPECT_EQ(one->thumbnails.after_jpeg.size(), 4u);
  EXPECT_TRUE(archive->GetChange((*all)[1].id)->thumbnails.before_jpeg.empty());
  EXPECT_EQ(archive->GetChange(999999).status().code(), StatusCode::kNotFound);

  auto map = archive->LoadChangeMap(*id);
  ASSERT_TRUE(map.ok()) << map.status().ToString();
  EXPECT_EQ(map->size(), 500u);
  EXPECT_EQ(archive->LoadChangeMap(*id + 100).status().code(), StatusCode::kNotFound);

  // Storing the pair again replaces the report (new ids, the old ones are gone).
  auto again = archive->StoreChangeReport(t.target, MakeReport(t.root, 10));
  ASSERT_TRUE(again.ok());
  EXPECT_NE(*again, *id);
  EXPECT_EQ(archive->ListChangeReports(t.asset)->size(), 1u);
  EXPECT_EQ(archive->GetChange((*all)[0].id).status().code(), StatusCode::kNotFound);
  EXPECT_EQ(archive->LoadChangeMap(*again)->size(), 10u);
}

TEST(ChangeReports, BadInputIsRefusedBeforeAnyWrite) {
  TempDir dir;
  auto archive = OpenOrDie(dir.db());
  const TwoSessions t = InsertTwoSessions(*archive);
  ASSERT_TRUE(archive->StoreChangeReport(t.target, MakeReport(t.root)).ok());
  const auto expect_refused = [&](NewChangeReport r, std::int64_t session, StatusCode code, const std::string& what) {
    const auto s = archive->StoreChangeReport(session, r);
    EXPECT_EQ(s.status().code(), code) << what << ": " << s.status().ToString();
    EXPECT_TRUE(Contains(s.status(), what)) << s.status().message();
    EXPECT_EQ(archive->ListChangeReports(t.asset)->size(), 1u);
    EXPECT_EQ(archive->FindChangeReport(t.target, t.root)->changes, 3);  // the stored one is intact
  };
  NewChangeReport r = MakeReport(t.root);
  r.report.changes[1].center.x() = NAN;
  expect_refused(r, t.target, StatusCode::kInvalidArgument, "change 1");
  r = MakeReport(t.root);
  r.report.changes[2].id = 5;
  expect_refused(r, t.target, StatusCode::kInvalidArgument, "ids");
  r = MakeReport(t.root);
  r.report.cores[3].change_id = 3;
  expect_refused(r, t.target, StatusCode::kInvalidArgument, "change_id");
  r = MakeReport(t.root);
  r.thumbnails.resize(1);
  expect_refused(r, t.target, StatusCode::kInvalidArgument, "thumbnail");
  expect_refused(MakeReport(t.target), t.target, StatusCode::kInvalidArgument, "another session");
  expect_refused(MakeReport(424242), t.target, StatusCode::kNotFound, "424242");
  const std::int64_t other_asset = *archive->CreateAsset("tunnel");
  const std::int64_t stranger = *archive->InsertSession(other_asset, MakeSession("stranger"));
  expect_refused(MakeReport(stranger), t.target, StatusCode::kInvalidArgument, "another asset");

  ChangeFilter f;
  f.asset_id = t.asset;
  f.region = Eigen::AlignedBox3d(Eigen::Vector3d(0, 0, 0), Eigen::Vector3d(NAN, 1, 1));
  EXPECT_EQ(archive->ListChanges(f).status().code(), StatusCode::kInvalidArgument);
  f.region = Eigen::AlignedBox3d(Eigen::Vector3d(1, 0, 0), Eigen::Vector3d(0, 1, 1));
  EXPECT_TRUE(Contains(archive->ListChanges(f).status(), "min > max"));
  f.region.reset();
  f.min_area_m2 = -1;
  EXPECT_EQ(archive->ListChanges(f).status().code(), StatusCode::kInvalidArgument);
  f.min_area_m2 = 0;
  f.asset_id = 9999;
  EXPECT_EQ(archive->ListChanges(f).status().code(), StatusCode::kNotFound);
}

TEST(ChangeReports, AFailedWriteLeavesNothing) {
  TempDir dir;
  ArchiveOptions o;
  auto archive = OpenOrDie(dir.db(), o);
  const TwoSessions t = InsertTwoSessions(*archive);
  archive.reset();
  o.testing_fail_after_rows = 2;  // the report row and one change, then fail
  archive = OpenOrDie(dir.db(), o);
  EXPECT_EQ(archive->StoreChangeReport(t.target, MakeReport(t.root)).status().code(), StatusCode::kInternal);
  archive.reset();
  archive = OpenOrDie(dir.db());
  EXPECT_TRUE(archive->ListChangeReports(t.asset)->empty());
  ChangeFilter f;
  f.asset_id = t.asset;
  EXPECT_TRUE(archive->ListChanges(f)->empty());
}

TEST(ChangeReports, DeletePolicyAndRealignment) {
  TempDir dir;
  auto archive = OpenOrDie(dir.db());
  const TwoSessions t = InsertTwoSessions(*archive);
  const std::int64_t third = *archive->InsertSession(t.asset, MakeSession("third", 40, 2, 200.0));
  ASSERT_TRUE(archive->StoreChangeReport(t.target, MakeReport(t.root)).ok());
  ASSERT_TRUE(archive->StoreChangeReport(third, MakeReport(t.target)).ok());
  // The reference of another session's report: refused, nothing deleted.
  Status s = archive->DeleteSession(t.target);
  EXPECT_EQ(s.code(), StatusCode::kFailedPrecondition) << s.ToString();
  EXPECT_TRUE(Contains(s, "change reports")) << s.message();
  EXPECT_EQ(archive->ListChangeReports(t.asset)->size(), 2u);
  // The target of reports only: deleting it takes its reports.
  ASSERT_TRUE(archive->DeleteSession(third).ok());
  EXPECT_EQ(archive->ListChangeReports(t.asset)->size(), 1u);
  // Forced: the reports against it go too.
  const std::int64_t fourth = *archive->InsertSession(t.asset, MakeSession("fourth", 40, 2, 300.0));
  ASSERT_TRUE(archive->StoreChangeReport(fourth, MakeReport(t.target)).ok());
  ASSERT_TRUE(archive->DeleteSession(t.target, true).ok());
  EXPECT_TRUE(archive->ListChangeReports(t.asset)->empty());
  ChangeFilter f;
  f.asset_id = t.asset;
  EXPECT_TRUE(archive->ListChanges(f)->empty());
  EXPECT_TRUE(archive->CheckIntegrity().ok());
  // A new alignment of a session drops the reports that compared its old placement.
  ASSERT_TRUE(archive->StoreChangeReport(fourth, MakeReport(t.root)).ok());
  ASSERT_TRUE(archive->StoreAlignment(fourth, MakeAlignment(MakeSession("fourth", 40, 2, 300.0), t.root, 0.1, 3)).ok());
  EXPECT_TRUE(archive->ListChangeReports(t.asset)->empty());
}

TEST(ChangeReports, OlderSchemaHasNone) {
  TempDir dir;
  ArchiveOptions o;
  o.testing_schema_version = 6;
  auto archive = OpenOrDie(dir.db(), o);
  const TwoSessions t = InsertTwoSessions(*archive);
  EXPECT_EQ(archive->StoreChangeReport(t.target, MakeReport(t.root)).status().code(), StatusCode::kFailedPrecondition);
  EXPECT_TRUE(archive->DeleteSession(t.target).ok());  // no change tables to consult
}

}  // namespace
}  // namespace vlma::storage_test
