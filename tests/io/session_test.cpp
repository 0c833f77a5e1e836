#include "io/session.h"

#include <algorithm>

#include <gtest/gtest.h>

#include "core/se3.h"
#include "test_util.h"

namespace vlma {
namespace {

namespace fs = std::filesystem;
using test::TempDir;
using test::WriteFile;

constexpr TimeNs kStart = 1700000000000000000;  // trajectory: kStart .. kStart + 1 s, 10 Hz
constexpr TimeNs kStep = 100000000;

TimeNs Stamp(int i) { return kStart + i * kStep; }
std::string Name(TimeNs t, const std::string& ext) { return std::to_string(t) + ext; }

Image SmallImage(int width = 64, int height = 48) {
  Image img;
  img.width = width;
  img.height = height;
  img.channels = 1;
  img.data.assign(static_cast<size_t>(width) * height, 128);
  return img;
}

/// Writes a valid session: trajectory, calibration, metadata, 3 images and 3 scans.
void WriteGoodSession(const fs::path& root) {
  Trajectory t;
  for (int i = 0; i <= 10; ++i) {
    t.stamps.push_back(Stamp(i));
    t.poses.push_back(MakePose(Eigen::Vector3d(0.5 * i, 0, 0), 0, 0, 0.01 * i));
  }
  ASSERT_TRUE(WriteTum(root / "trajectory.tum", t).ok());
  ASSERT_TRUE(WriteTum(root / "ground_truth.tum", t).ok());
  Calibration c;
  c.camera.width = 64;
  c.camera.height = 48;
  c.camera.fx = c.camera.fy = 50;
  c.camera.cx = 32;
  c.camera.cy = 24;
  ASSERT_TRUE(WriteCalibration(root / "calibration.yaml", c).ok());
  SessionMetadata m;
  m.asset = "bridge-12";
  m.capture_date = "2026-05-01";
  m.extra["operator"] = "kim";
  ASSERT_TRUE(WriteMetadata(root / "metadata.yaml", m).ok());
  fs::create_directories(root / "images");
  fs::create_directories(root / "scans");
  PointCloud cloud;
  cloud.points = {{1, 2, 3}, {4, 5, 6}};
  for (int i : {8, 2, 5}) {
    ASSERT_TRUE(WriteImage(root / "images" / Name(Stamp(i), ".png"), SmallImage()).ok());
  }
  ASSERT_TRUE(WritePcd(root / "scans" / Name(Stamp(1), ".pcd"), cloud).ok());
  ASSERT_TRUE(WritePly(root / "scans" / Name(Stamp(4), ".ply"), cloud).ok());
  ASSERT_TRUE(WriteKittiBin(root / "scans" / Name(Stamp(7), ".bin"), cloud).ok());
}

/// Loads and returns the report; `loaded` tells whether LoadSession succeeded.
SessionReport Load(const fs::path& root, bool* loaded = nullptr, SessionLoadOptions options = {}) {
  SessionReport report;
  auto session = LoadSession(root, options, &report);
  if (loaded) *loaded = session.ok();
  if (!session.ok()) {
    EXPECT_FALSE(report.ok());
    EXPECT_NE(session.status().message().find("error"), std::string::npos);
  }
  return report;
}

/// The issue about `file` (with `line` if non-zero) whose message contains `needle`, or nullptr.
const SessionIssue* FindIssue(const SessionReport& report, const std::string& file, int line,
                              const std::string& needle) {
  for (const auto& issue : report.issues) {
    if (issue.file == file && (line == 0 || issue.line == line) && issue.message.find(needle) != std::string::npos) {
      return &issue;
    }
  }
  return nullptr;
}

#define EXPECT_ISSUE(report, file, line, needle)                                            \
  EXPECT_NE(FindIssue(report, file, line, needle), nullptr) << "no issue " << file << ":" << line \
                                                            << " '" << needle << "' in\n" << (report).ToString()

TEST(Session, LoadsAGoodSession) {
  TempDir dir;
  WriteGoodSession(dir.path());
  SessionReport report;
  auto s = LoadSession(dir.path(), {}, &report);
  ASSERT_TRUE(s.ok()) << s.status().ToString();
  EXPECT_TRUE(report.issues.empty()) << report.ToString();
  EXPECT_EQ(s->trajectory.size(), 11u);
  ASSERT_TRUE(s->ground_truth.has_value());
  ASSERT_TRUE(s->calibration.has_value());
  EXPECT_EQ(s->calibration->camera.width, 64);
  EXPECT_EQ(s->metadata.asset, "bridge-12");
  EXPECT_EQ(s->metadata.extra.at("operator"), "kim");
  ASSERT_EQ(s->images.size(), 3u);
  EXPECT_EQ(s->images[0].stamp, Stamp(2));  // sorted by stamp
  EXPECT_EQ(s->images[2].stamp, Stamp(8));
  ASSERT_EQ(s->scans.size(), 3u);
  EXPECT_EQ(s->scans[1].stamp, Stamp(4));
  auto image = s->LoadImage(1);
  ASSERT_TRUE(image.ok());
  EXPECT_EQ(image->width, 64);
  for (size_t i = 0; i < 3; ++i) {
    auto scan = s->LoadScan(i);
    ASSERT_TRUE(scan.ok()) << scan.status().ToString();
    EXPECT_EQ(scan->size(), 2u);
  }
  EXPECT_EQ(s->LoadImage(3).status().code(), StatusCode::kOutOfRange);
  EXPECT_EQ(s->LoadScan(99).status().code(), StatusCode::kOutOfRange);
}

TEST(Session, LidarOnlySessionNeedsNoCalibration) {
  TempDir dir;
  WriteGoodSession(dir.path());
  fs::remove_all(dir / "images");
  fs::remove(dir / "calibration.yaml");
  bool loaded = false;
  const SessionReport report = Load(dir.path(), &loaded);
  EXPECT_TRUE(loaded) << report.ToString();
  SessionLoadOptions options;
  options.require_images = true;
  const SessionReport strict = Load(dir.path(), &loaded, options);
  EXPECT_FALSE(loaded);
  EXPECT_ISSUE(strict, "images/", 0, "no usable images");
}

TEST(Session, MissingDirectoryOrTrajectoryIsNotFound) {
  TempDir dir;
  EXPECT_EQ(LoadSession(dir / "nope").status().code(), StatusCode::kNotFound);
  WriteGoodSession(dir.path());
  fs::remove(dir / "trajectory.tum");
  SessionReport report;
  auto s = LoadSession(dir.path(), {}, &report);
  EXPECT_EQ(s.status().code(), StatusCode::kNotFound);
  EXPECT_NE(s.status().message().find("trajectory.tum"), std::string::npos) << s.status().message();
  EXPECT_ISSUE(report, "trajectory.tum", 0, "missing");
}

TEST(Session, MissingCalibrationWithImages) {
  TempDir dir;
  WriteGoodSession(dir.path());
  fs::remove(dir / "calibration.yaml");
  const SessionReport report = Load(dir.path());
  EXPECT_ISSUE(report, "calibration.yaml", 0, "missing, but the session has 3 images");
}

TEST(Session, ReportsEveryTrajectoryProblemWithLineAndField) {
  TempDir dir;
  WriteGoodSession(dir.path());
  std::string text = "# t x y z qx qy qz qw\n";
  for (int i = 0; i <= 10; ++i) {
    std::string line = std::to_string(Stamp(i) / 1000000000) + "." + std::to_string(Stamp(i) % 1000000000 / 100000000) +
                       "00000000 0 0 0 0 0 0 1\n";
    if (i == 2) line = "1700000000.200000000 nan 0 0 0 0 0 1\n";       // line 4
    if (i == 3) line = "1700000000.300000000 0 0 0 0 0 0 1.5\n";       // line 5
    if (i == 5) line = "1700000000.350000000 0 0 0 0 0 0 1\n";         // line 7: not after line 6 (0.4)
    if (i == 6) line = "1700000000.400000000 0 0 0 0 0 0 1\n";         // line 8: duplicate of line 6
    text += line;
  }
  WriteFile(dir / "trajectory.tum", text);
  const SessionReport report = Load(dir.path());
  const SessionIssue* nan = FindIssue(report, "trajectory.tum", 4, "not a finite number");
  ASSERT_NE(nan, nullptr) << report.ToString();
  EXPECT_EQ(nan->field, "tx");
  EXPECT_EQ(nan->ToString(), "error: trajectory.tum:4: field tx: not a finite number 'nan'");
  const SessionIssue* quat = FindIssue(report, "trajectory.tum", 5, "not unit length");
  ASSERT_NE(quat, nullptr) << report.ToString();
  EXPECT_EQ(quat->field, "quaternion");
  EXPECT_ISSUE(report, "trajectory.tum", 7, "is not after 1700000000.400000000 at line 6");
  EXPECT_ISSUE(report, "trajectory.tum", 8, "duplicate timestamp 1700000000.400000000 (also at line 6)");
  EXPECT_EQ(report.errors(), 4u) << report.ToString();
}

TEST(Session, BadFileNamesAndExtensions) {
  TempDir dir;
  WriteGoodSession(dir.path());
  WriteFile(dir / "images" / "frame_001.png", "x");
  WriteFile(dir / "images" / (std::to_string(Stamp(3)) + ".tif"), "x");
  WriteFile(dir / "images" / "12.5.png", "x");
  WriteFile(dir / "scans" / "99999999999999999999.pcd", "x");  // overflows int64
  WriteFile(dir / "scans" / (std::to_string(Stamp(3)) + ".las"), "x");
  fs::create_directories(dir / "scans" / "old");
  const SessionReport report = Load(dir.path());
  EXPECT_ISSUE(report, "images/frame_001.png", 0, "file name is not '<integer nanoseconds>.<ext>'");
  EXPECT_ISSUE(report, "images/" + std::to_string(Stamp(3)) + ".tif", 0, "unsupported extension '.tif'");
  EXPECT_ISSUE(report, "images/12.5.png", 0, "file name is not");
  EXPECT_ISSUE(report, "scans/99999999999999999999.pcd", 0, "file name is not");
  EXPECT_ISSUE(report, "scans/" + std::to_string(Stamp(3)) + ".las", 0, "expected .bin, .pcd, .ply");
  EXPECT_ISSUE(report, "scans/old", 0, "subdirectory ignored");
  EXPECT_EQ(report.errors(), 5u) << report.ToString();
  EXPECT_EQ(report.warnings(), 1u);
}

TEST(Session, FilesOutsideTheTrajectorySpan) {
  TempDir dir;
  WriteGoodSession(dir.path());
  const TimeNs late = Stamp(10) + 500000000;  // 0.5 s after the end
  const TimeNs early = Stamp(0) - 3000000000;  // 3 s before the start
  ASSERT_TRUE(WriteImage(dir / "images" / Name(late, ".png"), SmallImage()).ok());
  PointCloud cloud;
  cloud.points = {{1, 1, 1}};
  ASSERT_TRUE(WriteKittiBin(dir / "scans" / Name(early, ".bin"), cloud).ok());
  SessionReport report;
  auto s = LoadSession(dir.path(), {}, &report);
  EXPECT_FALSE(s.ok());
  EXPECT_ISSUE(report, "images/" + Name(late, ".png"), 0, "lies 0.500000000 s outside the trajectory span");
  EXPECT_ISSUE(report, "scans/" + Name(early, ".bin"), 0, "excluded");

  SessionLoadOptions options;
  options.time_tolerance_s = 1.0;  // the image is now within tolerance, the scan still is not
  s = LoadSession(dir.path(), options, &report);
  EXPECT_FALSE(s.ok());
  const SessionIssue* warning = FindIssue(report, "images/" + Name(late, ".png"), 0, "within the tolerance");
  ASSERT_NE(warning, nullptr) << report.ToString();
  EXPECT_EQ(warning->severity, SessionIssue::Severity::kWarning);
  fs::remove(dir / "scans" / Name(early, ".bin"));
  s = LoadSession(dir.path(), options, &report);
  ASSERT_TRUE(s.ok()) << s.status().ToString();
  EXPECT_EQ(s->images.size(), 4u);
  EXPECT_EQ(s->images.back().stamp, late);
  EXPECT_EQ(report.warnings(), 1u);
}

TEST(Session, EmptyUnreadableAndMismatchedFiles) {
  TempDir dir;
  WriteGoodSession(dir.path());
  WriteFile(dir / "scans" / Name(Stamp(2), ".pcd"), "");
  WriteFile(dir / "scans" / Name(Stamp(3), ".ply"), test::RandomBytes(100, 3));
  WriteFile(dir / "scans" / Name(Stamp(6), ".bin"), std::string(20, '\0'));
  PointCloud none;
  ASSERT_TRUE(WritePcd(dir / "scans" / Name(Stamp(9), ".pcd"), none).ok());
  WriteFile(dir / "images" / Name(Stamp(3), ".jpg"), "not a jpeg at all");
  ASSERT_TRUE(WriteImage(dir / "images" / Name(Stamp(4), ".png"), SmallImage(65, 48)).ok());
  ASSERT_TRUE(WriteImage(dir / "images" / Name(Stamp(6), ".jpg"), SmallImage(64, 50)).ok());
  bool loaded = true;
  const SessionReport report = Load(dir.path(), &loaded);
  EXPECT_FALSE(loaded);
  EXPECT_ISSUE(report, "scans/" + Name(Stamp(2), ".pcd"), 0, "empty file");
  EXPECT_ISSUE(report, "scans/" + Name(Stamp(3), ".ply"), 0, "not a PLY file");
  EXPECT_ISSUE(report, "scans/" + Name(Stamp(6), ".bin"), 0, "size 20 bytes is not a multiple of 16");
  EXPECT_ISSUE(report, "scans/" + Name(Stamp(9), ".pcd"), 0, "no points");
  EXPECT_ISSUE(report, "images/" + Name(Stamp(3), ".jpg"), 0, "not a PNG or JPEG");
  const SessionIssue* width = FindIssue(report, "images/" + Name(Stamp(4), ".png"), 0, "65x48");
  ASSERT_NE(width, nullptr) << report.ToString();
  EXPECT_EQ(width->field, "image_width");
  const SessionIssue* height = FindIssue(report, "images/" + Name(Stamp(6), ".jpg"), 0, "64x50");
  ASSERT_NE(height, nullptr) << report.ToString();
  EXPECT_EQ(height->field, "image_height");
  EXPECT_EQ(report.errors(), 7u) << report.ToString();
}

TEST(Session, CheckOptionsSkipContentChecks) {
  TempDir dir;
  WriteGoodSession(dir.path());
  WriteFile(dir / "scans" / Name(Stamp(3), ".ply"), "garbage");
  ASSERT_TRUE(WriteImage(dir / "images" / Name(Stamp(4), ".png"), SmallImage(65, 48)).ok());
  SessionLoadOptions options;
  options.check_scans = false;
  options.check_image_headers = false;
  SessionReport report;
  auto s = LoadSession(dir.path(), options, &report);
  ASSERT_TRUE(s.ok()) << s.status().ToString();
  EXPECT_EQ(s->scans.size(), 4u);
  EXPECT_FALSE(s->LoadScan(1).ok());  // the garbage scan (stamp 3), found only when loaded
}

TEST(Session, DuplicateStamps) {
  TempDir dir;
  WriteGoodSession(dir.path());
  ASSERT_TRUE(WriteImage(dir / "images" / ("0" + Name(Stamp(5), ".jpg")), SmallImage()).ok());
  PointCloud cloud;
  cloud.points = {{1, 1, 1}};
  ASSERT_TRUE(WriteKittiBin(dir / "scans" / Name(Stamp(1), ".bin"), cloud).ok());
  const SessionReport report = Load(dir.path());
  const std::string png = "images/" + Name(Stamp(5), ".png");
  const std::string jpg = "images/0" + Name(Stamp(5), ".jpg");
  EXPECT_TRUE(FindIssue(report, png, 0, "duplicate timestamp " + std::to_string(Stamp(5)) + " ns (also " + jpg) ||
              FindIssue(report, jpg, 0, "duplicate timestamp " + std::to_string(Stamp(5)) + " ns (also " + png))
      << report.ToString();
  EXPECT_ISSUE(report, "scans/" + Name(Stamp(1), ".pcd"), 0, "(also scans/" + Name(Stamp(1), ".bin") + ")");
  EXPECT_EQ(report.errors(), 2u) << report.ToString();
}

TEST(Session, SymlinksOutsideTheSessionAreReportedAndSkipped) {
  TempDir outside;
  ASSERT_TRUE(WriteImage(outside / "secret.png", SmallImage()).ok());
  WriteFile(outside / "calibration.yaml", "x: 1\n");
  TempDir dir;
  WriteGoodSession(dir.path());
  fs::create_symlink(outside / "secret.png", dir / "images" / Name(Stamp(9), ".png"));
  fs::create_symlink(dir / "images" / Name(Stamp(2), ".png"), dir / "images" / Name(Stamp(1), ".png"));  // inside: fine
  fs::create_symlink("../../" + outside.path().filename().string() + "/secret.png",
                     dir / "images" / Name(Stamp(7), ".png"));  // relative, escapes with ..
  fs::remove(dir / "calibration.yaml");
  fs::create_symlink(outside / "calibration.yaml", dir / "calibration.yaml");
  SessionReport report;
  auto s = LoadSession(dir.path(), {}, &report);
  EXPECT_FALSE(s.ok());
  EXPECT_ISSUE(report, "images/" + Name(Stamp(9), ".png"), 0, "symlink points outside the session directory");
  EXPECT_ISSUE(report, "images/" + Name(Stamp(7), ".png"), 0, "symlink points outside");
  EXPECT_ISSUE(report, "calibration.yaml", 0, "symlink points outside");
  EXPECT_EQ(FindIssue(report, "images/" + Name(Stamp(1), ".png"), 0, ""), nullptr) << report.ToString();
}

TEST(Session, CalibrationAndMetadataErrorsCarryLineAndField) {
  TempDir dir;
  WriteGoodSession(dir.path());
  std::string calib = test::ReadFile(dir / "calibration.yaml");
  calib.replace(calib.find("image_width: 64"), 15, "image_width: -64");
  WriteFile(dir / "calibration.yaml", calib);
  WriteFile(dir / "metadata.yaml", "asset: a\ncapture_date: 01/05/2026\n");
  const SessionReport report = Load(dir.path());
  // calibration.yaml as cv::FileStorage writes it: "%YAML:1.0", "---", camera_name, ...
  const SessionIssue* c = FindIssue(report, "calibration.yaml", 6, "must be positive");
  ASSERT_NE(c, nullptr) << report.ToString();
  EXPECT_EQ(c->field, "image_width");
  EXPECT_EQ(c->ToString(), "error: calibration.yaml:6: field image_width: must be positive, got -64");
  const SessionIssue* m = FindIssue(report, "metadata.yaml", 2, "not an ISO 8601 date");
  ASSERT_NE(m, nullptr) << report.ToString();
  EXPECT_EQ(m->field, "capture_date");
  // Images are checked against nothing (no valid calibration), but the missing file is not claimed.
  EXPECT_EQ(FindIssue(report, "calibration.yaml", 0, "missing"), nullptr);
}

TEST(Session, ReportFormatting) {
  SessionReport r;
  r.issues.push_back({SessionIssue::Severity::kError, "trajectory.tum", 12, "qw", "not a number 'abc'"});
  r.issues.push_back({SessionIssue::Severity::kWarning, "images/1.png", 0, "", "late"});
  EXPECT_EQ(r.ToString(), "error: trajectory.tum:12: field qw: not a number 'abc'\nwarning: images/1.png: late\n");
  EXPECT_EQ(r.errors(), 1u);
  EXPECT_EQ(r.warnings(), 1u);
  EXPECT_FALSE(r.ok());
}

TEST(Session, StampFromFileName) {
  EXPECT_EQ(StampFromFileName("images/1700000000123456789.png"), 1700000000123456789);
  EXPECT_EQ(StampFromFileName("0.bin"), 0);
  EXPECT_EQ(StampFromFileName("007.pcd"), 7);
  EXPECT_EQ(StampFromFileName("00000000000000000000000042.png"), 42);
  for (const char* bad : {"abc.png", ".png", "12", "12.", "-5.png", "1e9.png", "12.5.png", "12 .png",
                          "99999999999999999999.png", "9223372036854775808.png", "12.p-g"}) {
    EXPECT_FALSE(StampFromFileName(bad).has_value()) << bad;
  }
  EXPECT_EQ(StampFromFileName("9223372036854775807.png"), 9223372036854775807);
}

TEST(Metadata, RoundTripAndValidation) {
  TempDir dir;
  SessionMetadata m;
  m.asset = "tank #3: \"north\"";
  m.capture_date = "2026-05-01";
  m.camera = "cam-A";
  m.lidar = "";
  m.extra["weather"] = "rain, light";
  m.extra["speed limit"] = "30";
  ASSERT_TRUE(WriteMetadata(dir / "m.yaml", m).ok());
  auto back = ReadMetadata(dir / "m.yaml");
  ASSERT_TRUE(back.ok()) << back.status().ToString() << "\n" << test::ReadFile(dir / "m.yaml");
  EXPECT_EQ(back->asset, m.asset);
  EXPECT_EQ(back->capture_date, m.capture_date);
  EXPECT_EQ(back->camera, m.camera);
  EXPECT_EQ(back->lidar, "");
  EXPECT_EQ(back->extra, m.extra);
  auto sample = ReadMetadata(test::DataDir() / "metadata.yaml");
  ASSERT_TRUE(sample.ok()) << sample.status().ToString();
  EXPECT_EQ(sample->asset, "substation-7 / transformer bay");
  EXPECT_EQ(sample->lidar, "Ouster OS1-64");
  EXPECT_EQ(sample->extra.at("weather"), "overcast");
  m.capture_date = "May 1st";
  EXPECT_FALSE(WriteMetadata(dir / "m.yaml", m).ok());
  m.capture_date = "";
  m.extra["asset"] = "clash";
  EXPECT_FALSE(WriteMetadata(dir / "m.yaml", m).ok());
  WriteFile(dir / "bad.yaml", "asset: [1, 2]\n");
  EXPECT_NE(ReadMetadata(dir / "bad.yaml").status().message().find("bad.yaml:1: field 'asset'"), std::string::npos);
  WriteFile(dir / "empty.yaml", "");
  EXPECT_TRUE(ReadMetadata(dir / "empty.yaml").ok());
  const std::string good = test::ReadFile(test::DataDir() / "metadata.yaml");
  for (unsigned seed = 0; seed < 20; ++seed) {
    WriteFile(dir / "g.yaml", test::RandomBytes(150, seed));
    EXPECT_FALSE(ReadMetadata(dir / "g.yaml").ok());
    WriteFile(dir / "t.yaml", good.substr(0, good.size() * seed / 20));
    (void)ReadMetadata(dir / "t.yaml").ok();  // a cut may still be valid; never a crash
  }
}

}  // namespace
}  // namespace vlma
