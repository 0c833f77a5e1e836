// The upload archive format (server/tar.h): round trips, system tar, unsafe and corrupt
// archives.
#include "server/tar.h"

#include <gtest/gtest.h>

#include <cstdlib>
#include <fstream>
#include <functional>
#include <string>

#include "service_fixtures.h"

namespace vlma::server {
namespace {

namespace fs = std::filesystem;
namespace v1 = ::vlma::v1;
using namespace service_fixtures;  // NOLINT(google-build-using-namespace): the shared fixtures

// ================================================================ tar

TEST(Tar, RoundTripsASessionDirectory) {
  const fs::path src = FreshDir("tar_src");
  fs::create_directories(src / "scans");
  std::ofstream(src / "trajectory.tum") << "1 0 0 0 0 0 0 1\n";
  std::ofstream(src / "scans" / "1.bin") << std::string(1000, 'x');
  const std::string long_name = "scans/" + std::string(120, '7') + ".bin";  // > 100 bytes: ustar prefix
  std::ofstream(src / long_name) << "y";
  auto bytes = WriteTar(src);
  ASSERT_TRUE(bytes.ok()) << bytes.status().ToString();
  EXPECT_EQ(bytes->size() % 512, 0u);
  auto again = WriteTar(src);
  ASSERT_TRUE(again.ok());
  EXPECT_EQ(*bytes, *again) << "the writer must be deterministic";
  const fs::path tar = FreshDir("tar_file") / "x.tar";
  std::ofstream(tar, std::ios::binary) << ToString(*bytes);
  const fs::path dst = FreshDir("tar_dst");
  auto stats = ExtractTar(tar, dst);
  ASSERT_TRUE(stats.ok()) << stats.status().ToString();
  EXPECT_EQ(stats->files, 3u);
  EXPECT_EQ(fs::file_size(dst / "scans" / "1.bin"), 1000u);
  EXPECT_TRUE(fs::exists(dst / long_name));
}

TEST(Tar, InteroperatesWithSystemTar) {
  if (std::system("tar --version > /dev/null 2>&1") != 0) GTEST_SKIP() << "no tar(1)";
  const fs::path src = FreshDir("tar_interop_src");
  fs::create_directories(src / "images");
  fs::create_directories(src / "scans");
  std::ofstream(src / "metadata.yaml") << "asset: x\n";
  std::ofstream(src / "images" / "1700000000100000000.jpg") << std::string(777, 'i');
  const std::string long_name = "scans/" + std::string(110, '1') + ".bin";
  std::ofstream(src / long_name) << std::string(513, 's');
  const auto same = [&](const fs::path& dst) {
    EXPECT_EQ(fs::file_size(dst / "metadata.yaml"), 9u);
    EXPECT_EQ(fs::file_size(dst / "images" / "1700000000100000000.jpg"), 777u);
    EXPECT_EQ(fs::file_size(dst / long_name), 513u);
  };
  for (const std::string format : {"gnu", "pax", "ustar"}) {
    if (format == "ustar") fs::rename(src / long_name, src / "scans" / "2.bin");  // ustar cannot hold it
    const fs::path tar = FreshDir("tar_interop_" + format) / "x.tar";
    const std::string cmd = "tar --format=" + format + " -C " + src.string() + " -cf " + tar.string() + " .";
    ASSERT_EQ(std::system(cmd.c_str()), 0) << cmd;
    const fs::path dst = FreshDir("tar_interop_dst_" + format);
    auto stats = ExtractTar(tar, dst);
    ASSERT_TRUE(stats.ok()) << format << ": " << stats.status().ToString();
    EXPECT_EQ(stats->files, 3u) << format;
    if (format != "ustar") same(dst);
  }
  fs::rename(src / "scans" / "2.bin", src / long_name);
  auto ours = WriteTar(src);
  ASSERT_TRUE(ours.ok());
  const fs::path tar = FreshDir("tar_interop_ours") / "x.tar";
  std::ofstream(tar, std::ios::binary) << ToString(*ours);
  const fs::path dst = FreshDir("tar_interop_dst_ours");
  const std::string cmd = "tar -C " + dst.string() + " -xf " + tar.string();
  ASSERT_EQ(std::system(cmd.c_str()), 0) << cmd;
  same(dst);
}

Status ExtractOne(const std::function<void(TarWriter&)>& add) {
  std::string out;
  TarWriter w([&out](const char* d, size_t n) {
    out.append(d, n);
    return Status::Ok();
  });
  add(w);
  EXPECT_TRUE(w.Finish().ok());
  const fs::path tar = FreshDir("tar_bad") / "x.tar";
  std::ofstream(tar, std::ios::binary) << out;
  return ExtractTar(tar, FreshDir("tar_bad_dst")).status();
}

TEST(Tar, RefusesUnsafeEntriesNamingThem) {
  const struct {
    std::function<void(TarWriter&)> add;
    std::string expect;
  } cases[] = {
      {[](TarWriter& w) { (void)w.AddFile("../evil.txt", "x"); }, "'..'"},
      {[](TarWriter& w) { (void)w.AddFile("scans/../../evil", "x"); }, "'..'"},
      {[](TarWriter& w) { (void)w.AddFile("/etc/passwd", "x"); }, "absolute"},
      {[](TarWriter& w) { (void)w.AddRaw("scans/1.bin", '2', "/etc/passwd", ""); }, "symbolic link"},
      {[](TarWriter& w) { (void)w.AddRaw("scans/1.bin", '1', "trajectory.tum", ""); }, "hard link"},
      {[](TarWriter& w) { (void)w.AddRaw("scans/dev", '3', "", ""); }, "character device"},
      {[](TarWriter& w) { (void)w.AddFile("notes.txt", "x"); }, "outside the session layout"},
      {[](TarWriter& w) { (void)w.AddFile("scans/sub/1.bin", "x"); }, "outside the session layout"},
      {[](TarWriter& w) {
         (void)w.AddFile("trajectory.tum", "a");
         (void)w.AddFile("./trajectory.tum", "b");
       },
       "duplicate"},
  };
  for (const auto& c : cases) {
    const Status s = ExtractOne(c.add);
    EXPECT_EQ(s.code(), StatusCode::kInvalidArgument) << s.ToString();
    EXPECT_NE(s.message().find(c.expect), std::string::npos) << s.message();
    EXPECT_NE(s.message().find("tar entry "), std::string::npos) << s.message();
  }
}

TEST(Tar, RefusesCorruptAndTruncatedArchives) {
  std::string out;
  TarWriter w([&out](const char* d, size_t n) {
    out.append(d, n);
    return Status::Ok();
  });
  ASSERT_TRUE(w.AddFile("trajectory.tum", std::string(3000, 'a')).ok());
  ASSERT_TRUE(w.Finish().ok());
  const fs::path dir = FreshDir("tar_corrupt");
  std::string corrupt = out;
  corrupt[10] ^= 1;  // in the name: checksum no longer matches
  std::ofstream(dir / "c.tar", std::ios::binary) << corrupt;
  Status s = ExtractTar(dir / "c.tar", dir / "c").status();
  EXPECT_NE(s.message().find("checksum"), std::string::npos) << s.message();
  std::ofstream(dir / "t.tar", std::ios::binary) << out.substr(0, 512 + 1000);
  s = ExtractTar(dir / "t.tar", dir / "t").status();
  EXPECT_NE(s.message().find("truncated"), std::string::npos) << s.message();
  std::ofstream(dir / "g.tar", std::ios::binary) << std::string(1024, 'g');
  s = ExtractTar(dir / "g.tar", dir / "g").status();
  EXPECT_NE(s.message().find("ustar"), std::string::npos) << s.message();
}

}  // namespace
}  // namespace vlma::server
