#include "io/pointcloud.h"

#include <cmath>
#include <cstring>
#include <random>

#include <gtest/gtest.h>

#include "test_util.h"

namespace vlma {
namespace {

using test::DataDir;
using test::TempDir;
using test::WriteFile;

PointCloud RandomCloud(size_t n, bool with_intensity, unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(-50.f, 50.f);
  PointCloud c;
  for (size_t i = 0; i < n; ++i) {
    c.points.emplace_back(u(rng), u(rng), u(rng) / 10);
    if (with_intensity) c.intensity.push_back(std::abs(u(rng)));
  }
  return c;
}

void ExpectSameCloud(const PointCloud& a, const PointCloud& b) {
  ASSERT_EQ(a.size(), b.size());
  ASSERT_EQ(a.has_intensity(), b.has_intensity());
  for (size_t i = 0; i < a.size(); ++i) {
    ASSERT_EQ(a.points[i], b.points[i]) << "point " << i;
    if (a.has_intensity()) {
      ASSERT_EQ(a.intensity[i], b.intensity[i]) << "intensity " << i;
    }
  }
}

/// Little/big-endian byte building for hand-made binary files.
struct Bytes {
  std::string s;
  template <class T>
  Bytes& Put(T v, bool big_endian = false) {
    char b[sizeof(T)];
    std::memcpy(b, &v, sizeof(T));
    if (big_endian) std::reverse(b, b + sizeof(T));
    s.append(b, sizeof(T));
    return *this;
  }
  Bytes& Text(const std::string& t) {
    s += t;
    return *this;
  }
};

/// Start of the last line of a text file (cutting beyond it may leave a valid, shorter number).
size_t LastLineStart(const std::string& text) { return text.rfind('\n', text.size() - 2) + 1; }

/// Every truncation to fewer than `limit` bytes (default: the whole file) must fail, never crash.
template <class Reader>
void ExpectTruncationsFail(const std::string& good, const std::filesystem::path& file, Reader read,
                           size_t limit = std::string::npos) {
  limit = std::min(limit, good.size());
  const size_t step = std::max<size_t>(1, limit / 97);
  for (size_t cut = 0; cut < limit; cut += step) {
    WriteFile(file, good.substr(0, cut));
    auto r = read(file);
    EXPECT_FALSE(r.ok()) << "cut at " << cut << " of " << good.size();
    if (!r.ok()) {
      EXPECT_NE(r.status().message().find(file.filename().string()), std::string::npos) << r.status().message();
    }
  }
}

/// Random garbage and random mutations of a good file: any status, never a crash.
template <class Reader>
void ExpectSurvivesGarbage(const std::string& good, const std::filesystem::path& file, Reader read) {
  for (unsigned seed = 0; seed < 30; ++seed) {
    WriteFile(file, test::RandomBytes(64 + seed * 37, seed));
    EXPECT_FALSE(read(file).ok()) << "garbage seed " << seed;
    WriteFile(file, test::Mutate(good, 1 + static_cast<int>(seed % 8), seed));
    auto r = read(file);
    if (r.ok()) {
      EXPECT_EQ(r->intensity.empty() ? r->size() : r->intensity.size(), r->size());
    }
  }
}

// ---------------------------------------------------------------- LZF

TEST(Lzf, RoundTripsVariousInputs) {
  std::vector<std::vector<unsigned char>> inputs = {{}, {'a'}, {'a', 'b'}, {'a', 'a', 'a'}};
  const std::string random = test::RandomBytes(5000, 1);
  inputs.emplace_back(random.begin(), random.end());
  std::vector<unsigned char> repetitive;
  for (int i = 0; i < 100000; ++i) repetitive.push_back(static_cast<unsigned char>((i / 7) % 5));
  inputs.push_back(repetitive);
  std::vector<unsigned char> mixed;  // long zero runs (more than 264 bytes) and text
  for (int i = 0; i < 3000; ++i) mixed.push_back(i % 1000 < 600 ? 0 : static_cast<unsigned char>(i * 31));
  inputs.push_back(mixed);
  for (const auto& in : inputs) {
    const auto packed = LzfCompress(in.data(), in.size());
    auto out = LzfDecompress(packed.data(), packed.size(), in.size());
    ASSERT_TRUE(out.ok()) << out.status().ToString() << " size " << in.size();
    EXPECT_EQ(*out, in);
  }
  std::vector<unsigned char> blocks;  // one random block repeated: long back-references
  for (int i = 0; i < 100; ++i) blocks.insert(blocks.end(), random.begin(), random.begin() + 1000);
  const auto packed = LzfCompress(blocks.data(), blocks.size());
  EXPECT_LT(packed.size(), blocks.size() / 20);
  auto out = LzfDecompress(packed.data(), packed.size(), blocks.size());
  ASSERT_TRUE(out.ok());
  EXPECT_EQ(*out, blocks);
}

TEST(Lzf, DecodesHandMadeStream) {
  // literal "abc", back-reference len 3 offset 3, then an extended overlapping run of 'c'.
  const std::vector<unsigned char> stream = {0x02, 'a', 'b', 'c', (1 << 5) | 0, 2, 0xE0, 3, 0};
  auto out = LzfDecompress(stream.data(), stream.size(), 6 + 12);
  ASSERT_TRUE(out.ok()) << out.status().ToString();
  EXPECT_EQ(std::string(out->begin(), out->end()), "abcabc" + std::string(12, 'c'));
}

TEST(Lzf, RejectsCorruptInput) {
  const std::vector<unsigned char> before_start = {0x00, 'a', (1 << 5), 5};
  EXPECT_EQ(LzfDecompress(before_start.data(), before_start.size(), 4).status().code(), StatusCode::kDataLoss);
  const std::vector<unsigned char> short_literal = {0x05, 'a', 'b'};
  EXPECT_NE(LzfDecompress(short_literal.data(), short_literal.size(), 6).status().message().find("corrupt"),
            std::string::npos);
  const std::vector<unsigned char> ok = {0x02, 'a', 'b', 'c'};
  EXPECT_NE(LzfDecompress(ok.data(), ok.size(), 4).status().message().find("expected 4"), std::string::npos);
  EXPECT_FALSE(LzfDecompress(ok.data(), ok.size(), 2).ok());
  // A lying size must not allocate: 4 bytes cannot expand to a terabyte.
  EXPECT_EQ(LzfDecompress(ok.data(), ok.size(), size_t{1} << 40).status().code(), StatusCode::kDataLoss);
  const std::vector<unsigned char> truncated_ref = {0x00, 'a', 0xE0};
  EXPECT_FALSE(LzfDecompress(truncated_ref.data(), truncated_ref.size(), 20).ok());
  for (unsigned seed = 0; seed < 50; ++seed) {
    const std::string g = test::RandomBytes(200, seed);
    (void)LzfDecompress(reinterpret_cast<const unsigned char*>(g.data()), g.size(), 1000).ok();
  }
}

// ---------------------------------------------------------------- PCD

TEST(Pcd, RoundTripsAllEncodings) {
  TempDir dir;
  for (bool with_i : {true, false}) {
    const PointCloud cloud = RandomCloud(777, with_i, 7);
    for (auto enc : {PcdEncoding::kAscii, PcdEncoding::kBinary, PcdEncoding::kBinaryCompressed}) {
      const auto path = dir / "c.pcd";
      ASSERT_TRUE(WritePcd(path, cloud, enc).ok());
      CloudReadInfo info;
      auto back = ReadPcd(path, &info);
      ASSERT_TRUE(back.ok()) << back.status().ToString();
      ExpectSameCloud(*back, cloud);
      EXPECT_EQ(info.dropped_non_finite, 0u);
    }
  }
}

TEST(Pcd, RoundTripsEmptyCloud) {
  TempDir dir;
  for (auto enc : {PcdEncoding::kAscii, PcdEncoding::kBinary, PcdEncoding::kBinaryCompressed}) {
    ASSERT_TRUE(WritePcd(dir / "e.pcd", PointCloud{}, enc).ok());
    auto back = ReadPcd(dir / "e.pcd");
    ASSERT_TRUE(back.ok()) << back.status().ToString();
    EXPECT_TRUE(back->empty());
  }
}

TEST(Pcd, WriterHeaderIsStandard) {
  TempDir dir;
  ASSERT_TRUE(WritePcd(dir / "h.pcd", RandomCloud(3, true, 1), PcdEncoding::kBinaryCompressed).ok());
  const std::string text = test::ReadFile(dir / "h.pcd");
  EXPECT_NE(text.find("VERSION 0.7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n"
                      "WIDTH 3\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 3\nDATA binary_compressed\n"),
            std::string::npos);
}

/// A hand-written ASCII PCD: mixed field types, one NaN point.
constexpr const char* kAsciiPcd = R"(# .PCD v0.7 - Point Cloud Data file format
VERSION 0.7
FIELDS x y z rgb intensity ring
SIZE 4 4 4 4 2 1
TYPE F F F F U U
COUNT 1 1 1 1 1 1
WIDTH 5
HEIGHT 1
VIEWPOINT 0 0 0 1 0 0 0
POINTS 5
DATA ascii
1.5 -0.25 0.125 4.2108e+06 120 0
2.75 0.5 -1 4.2108e+06 255 1
nan nan nan 0 0 2
-3.5 10.25 0.5 4.2108e+06 7 3
100 -200 3.25e-1 4.2108e+06 65535 63
)";

TEST(Pcd, ReadsAsciiWithMixedFieldsAndDropsNaN) {
  test::TempDir dir;
  test::WriteFile(dir / "cloud_ascii.pcd", kAsciiPcd);
  CloudReadInfo info;
  auto c = ReadPcd(dir / "cloud_ascii.pcd", &info);
  ASSERT_TRUE(c.ok()) << c.status().ToString();
  ASSERT_EQ(c->size(), 4u);
  EXPECT_EQ(info.dropped_non_finite, 1u);
  EXPECT_EQ(c->points[1], Eigen::Vector3f(2.75f, 0.5f, -1.f));
  ASSERT_TRUE(c->has_intensity());
  EXPECT_EQ(c->intensity[1], 255.f);
  EXPECT_EQ(c->intensity[3], 65535.f);
  EXPECT_FLOAT_EQ(c->points[3].z(), 0.325f);
}

/// Header for x y z as F8, an unknown 3-float field, intensity U1 and a 2-byte signed ring.
std::string MixedHeader(const std::string& points, const std::string& data, const std::string& width = "") {
  return "# .PCD v0.7\nVERSION 0.7\nFIELDS x normal y z intensity ring\nSIZE 8 4 8 8 1 2\nTYPE F F F F U I\n"
         "COUNT 1 3 1 1 1 1\nWIDTH " +
         (width.empty() ? points : width) + "\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS " + points + "\nDATA " + data +
         "\n";
}

struct MixedPoint {
  double x, y, z;
  unsigned char intensity;
  short ring;
};
const MixedPoint kMixed[] = {{1.5, -2.25, 3.125, 7, -3}, {1e3, 2e-3, -4.5, 255, 12}, {-0.5, 0.25, 0, 0, 0}};

TEST(Pcd, ReadsBinaryWithAnySizesTypesAndCounts) {
  Bytes b;
  b.Text(MixedHeader("3", "binary"));
  for (const auto& p : kMixed) {
    b.Put(p.x).Put(9.f).Put(9.f).Put(9.f).Put(p.y).Put(p.z).Put(p.intensity).Put(p.ring);
  }
  TempDir dir;
  WriteFile(dir / "m.pcd", b.s);
  auto c = ReadPcd(dir / "m.pcd");
  ASSERT_TRUE(c.ok()) << c.status().ToString();
  ASSERT_EQ(c->size(), 3u);
  for (size_t i = 0; i < 3; ++i) {
    EXPECT_EQ(c->points[i], Eigen::Vector3d(kMixed[i].x, kMixed[i].y, kMixed[i].z).cast<float>());
    EXPECT_EQ(c->intensity[i], kMixed[i].intensity);
  }
}

TEST(Pcd, ReadsBinaryCompressedColumnWise) {
  Bytes soa;  // struct of arrays: every field's values for all points, field after field
  for (const auto& p : kMixed) soa.Put(p.x);
  for (size_t i = 0; i < 3; ++i) soa.Put(9.f).Put(9.f).Put(9.f);
  for (const auto& p : kMixed) soa.Put(p.y);
  for (const auto& p : kMixed) soa.Put(p.z);
  for (const auto& p : kMixed) soa.Put(p.intensity);
  for (const auto& p : kMixed) soa.Put(p.ring);
  const auto packed = LzfCompress(reinterpret_cast<const unsigned char*>(soa.s.data()), soa.s.size());
  Bytes b;
  b.Text(MixedHeader("3", "binary_compressed"))
      .Put(static_cast<std::uint32_t>(packed.size()))
      .Put(static_cast<std::uint32_t>(soa.s.size()));
  b.s.append(packed.begin(), packed.end());
  TempDir dir;
  WriteFile(dir / "m.pcd", b.s);
  auto c = ReadPcd(dir / "m.pcd");
  ASSERT_TRUE(c.ok()) << c.status().ToString();
  ASSERT_EQ(c->size(), 3u);
  for (size_t i = 0; i < 3; ++i) {
    EXPECT_EQ(c->points[i], Eigen::Vector3d(kMixed[i].x, kMixed[i].y, kMixed[i].z).cast<float>());
    EXPECT_EQ(c->intensity[i], kMixed[i].intensity);
  }
  ExpectTruncationsFail(b.s, dir / "t.pcd", [](const auto& p) { return ReadPcd(p); });
}

TEST(Pcd, IntegerCoordinatesAndNoIntensity) {
  Bytes b;
  b.Text("FIELDS x y z\nSIZE 4 2 1\nTYPE I U I\nWIDTH 2\nHEIGHT 1\nPOINTS 2\nDATA binary\n");
  b.Put(std::int32_t{-70000}).Put(std::uint16_t{65000}).Put(std::int8_t{-128});
  b.Put(std::int32_t{5}).Put(std::uint16_t{6}).Put(std::int8_t{7});
  TempDir dir;
  WriteFile(dir / "i.pcd", b.s);
  auto c = ReadPcd(dir / "i.pcd");
  ASSERT_TRUE(c.ok()) << c.status().ToString();
  EXPECT_EQ(c->points[0], Eigen::Vector3f(-70000.f, 65000.f, -128.f));
  EXPECT_FALSE(c->has_intensity());
}

TEST(Pcd, TruncatedFilesFail) {
  TempDir dir;
  const PointCloud cloud = RandomCloud(50, true, 3);
  for (auto enc : {PcdEncoding::kBinary, PcdEncoding::kBinaryCompressed, PcdEncoding::kAscii}) {
    ASSERT_TRUE(WritePcd(dir / "g.pcd", cloud, enc).ok());
    const std::string good = test::ReadFile(dir / "g.pcd");
    ExpectTruncationsFail(good, dir / "t.pcd", [](const auto& p) { return ReadPcd(p); },
                          enc == PcdEncoding::kAscii ? LastLineStart(good) + 1 : good.size());
  }
}

TEST(Pcd, AbsurdHeaderCountsFailWithoutAllocating) {
  TempDir dir;
  const std::string header_tail = "HEIGHT 1\nPOINTS 1000000000000\n";
  for (const char* data : {"binary", "ascii", "binary_compressed"}) {
    Bytes b;
    b.Text(std::string("FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1000000000000\n") + header_tail + "DATA " +
           data + "\n");
    b.Put(std::uint32_t{4}).Put(std::uint32_t{0xFFFFFFF0u}).Text("0 0 0 0 0 0");
    WriteFile(dir / "huge.pcd", b.s);
    const Status s = ReadPcd(dir / "huge.pcd").status();
    EXPECT_EQ(s.code(), StatusCode::kDataLoss) << data << ": " << s.ToString();
  }
  // Counts that overflow 64 bits when multiplied.
  WriteFile(dir / "overflow.pcd",
            "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 18446744073709551615\nHEIGHT 3\nDATA binary\n");
  EXPECT_NE(ReadPcd(dir / "overflow.pcd").status().message().find("overflows"), std::string::npos);
  WriteFile(dir / "wide.pcd", "FIELDS x y z\nSIZE 8 8 8\nTYPE F F F\nCOUNT 1 1 1048576\nWIDTH 1\nPOINTS 1\nDATA binary\n");
  EXPECT_EQ(ReadPcd(dir / "wide.pcd").status().code(), StatusCode::kDataLoss);
}

TEST(Pcd, InconsistentHeadersFailNamingTheProblem) {
  TempDir dir;
  const auto expect = [&](const std::string& text, const std::string& needle) {
    WriteFile(dir / "h.pcd", text);
    const Status s = ReadPcd(dir / "h.pcd").status();
    EXPECT_FALSE(s.ok()) << text;
    EXPECT_NE(s.message().find(needle), std::string::npos) << s.message();
    EXPECT_NE(s.message().find("h.pcd"), std::string::npos) << s.message();
  };
  expect("FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 2\nHEIGHT 2\nPOINTS 3\nDATA ascii\n", "WIDTH * HEIGHT = 4 but POINTS = 3");
  expect("FIELDS x y z\nSIZE 4 4\nTYPE F F F\nWIDTH 1\nDATA ascii\n1 2 3\n", "3 FIELDS but 2 SIZE");
  expect("FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1\nWIDTH 1\nDATA ascii\n1 2 3\n", "COUNT");
  expect("FIELDS x y intensity\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\nDATA ascii\n1 2 3\n", "no field 'z'");
  expect("FIELDS x y z\nSIZE 4 4 3\nTYPE F F F\nWIDTH 1\nDATA ascii\n1 2 3\n", "field 'z': SIZE '3'");
  expect("FIELDS x y z\nSIZE 4 4 2\nTYPE F F F\nWIDTH 1\nDATA ascii\n1 2 3\n", "TYPE F needs SIZE 4 or 8");
  expect("FIELDS x y z\nSIZE 4 4 4\nTYPE F F Q\nWIDTH 1\nDATA ascii\n1 2 3\n", "TYPE 'Q'");
  expect("FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\nDATA lzma\n", "unsupported encoding 'lzma'");
  expect("FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH -1\nDATA ascii\n", "field 'WIDTH'");
  expect("FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\n", "no DATA line");
  expect("FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nBOGUS 1\nWIDTH 1\nDATA ascii\n", "unknown keyword 'BOGUS'");
  expect("FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 2\nDATA ascii\n1 2 3\n4 5 6\n7 8 9\n", "more data lines than POINTS");
  expect("FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 2\nDATA ascii\n1 2 3\n4 5\n", "h.pcd:7: expected 3 values per point, got 2");
  expect("FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\nDATA ascii\n1 abc 3\n", "h.pcd:6: field 'y': not a number 'abc'");
  Bytes bad_lzf;  // 5 compressed bytes (a literal run of 4) for a 12-byte point
  bad_lzf.Text("FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\nDATA binary_compressed\n")
      .Put(std::uint32_t{5})
      .Put(std::uint32_t{12})
      .Text("\x03zzzz");
  expect(bad_lzf.s, "LZF: decompressed to 4 bytes, expected 12");
  expect("", "no DATA line");
}

TEST(Pcd, SurvivesGarbage) {
  TempDir dir;
  for (auto enc : {PcdEncoding::kBinary, PcdEncoding::kBinaryCompressed, PcdEncoding::kAscii}) {
    ASSERT_TRUE(WritePcd(dir / "g.pcd", RandomCloud(40, true, 2), enc).ok());
    ExpectSurvivesGarbage(test::ReadFile(dir / "g.pcd"), dir / "x.pcd", [](const auto& p) { return ReadPcd(p); });
  }
}

TEST(Pcd, WriterRejectsMismatchedIntensity) {
  PointCloud c = RandomCloud(3, true, 1);
  c.intensity.pop_back();
  TempDir dir;
  EXPECT_EQ(WritePcd(dir / "x.pcd", c).code(), StatusCode::kInvalidArgument);
}

// ---------------------------------------------------------------- PLY

TEST(Ply, RoundTripsAsciiAndBinary) {
  TempDir dir;
  for (bool with_i : {true, false}) {
    const PointCloud cloud = RandomCloud(500, with_i, 11);
    for (auto enc : {PlyEncoding::kAscii, PlyEncoding::kBinaryLittleEndian}) {
      ASSERT_TRUE(WritePly(dir / "c.ply", cloud, enc).ok());
      auto back = ReadPly(dir / "c.ply");
      ASSERT_TRUE(back.ok()) << back.status().ToString();
      ExpectSameCloud(*back, cloud);
    }
  }
}

TEST(Ply, WritesColours) {
  TempDir dir;
  const PointCloud cloud = RandomCloud(3, true, 1);
  const std::vector<std::array<unsigned char, 3>> colors = {{255, 0, 0}, {0, 255, 0}, {1, 2, 3}};
  for (auto enc : {PlyEncoding::kAscii, PlyEncoding::kBinaryLittleEndian}) {
    ASSERT_TRUE(WritePly(dir / "c.ply", cloud, enc, &colors).ok());
    const std::string text = test::ReadFile(dir / "c.ply");
    EXPECT_NE(text.find("property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n"),
              std::string::npos);
    auto back = ReadPly(dir / "c.ply");
    ASSERT_TRUE(back.ok()) << back.status().ToString();
    ExpectSameCloud(*back, cloud);
  }
  EXPECT_NE(test::ReadFile(dir / "c.ply").find(std::string("\xff\0\0", 3)), std::string::npos);
  const std::vector<std::array<unsigned char, 3>> too_few = {{1, 2, 3}};
  EXPECT_EQ(WritePly(dir / "c.ply", cloud, PlyEncoding::kAscii, &too_few).code(), StatusCode::kInvalidArgument);
}

/// A hand-written ASCII PLY mesh: vertices with intensity, then faces.
constexpr const char* kAsciiPly = R"(ply
format ascii 1.0
comment a tetrahedron: vertices with colour and intensity, then faces (list property)
element vertex 4
property float x
property float y
property float z
property uchar red
property uchar green
property uchar blue
property float intensity
element face 4
property list uchar int vertex_indices
end_header
0 0 0 255 0 0 0.5
1 0 0 0 255 0 1.5
0 1 0 0 0 255 2.5
0 0 1 255 255 255 3.5
3 0 1 2
3 0 1 3
3 0 2 3
3 1 2 3
)";

TEST(Ply, ReadsAsciiMeshSkippingFaces) {
  test::TempDir dir;
  test::WriteFile(dir / "mesh_ascii.ply", kAsciiPly);
  auto c = ReadPly(dir / "mesh_ascii.ply");
  ASSERT_TRUE(c.ok()) << c.status().ToString();
  ASSERT_EQ(c->size(), 4u);
  EXPECT_EQ(c->points[3], Eigen::Vector3f(0, 0, 1));
  EXPECT_EQ(c->intensity, (std::vector<float>{0.5f, 1.5f, 2.5f, 3.5f}));
}

/// Binary PLY: an element with a list before the vertices, doubles + int intensity in the
/// vertices, faces after them.
std::string BinaryPly(bool big, const std::string& vertex_count = "3") {
  Bytes b;
  b.Text(std::string("ply\nformat ") + (big ? "binary_big_endian" : "binary_little_endian") +
         " 1.0\ncomment test\nobj_info none\nelement material 2\nproperty list uchar float coeffs\n"
         "property ushort id\nelement vertex " +
         vertex_count +
         "\nproperty double x\nproperty short pad\nproperty double y\nproperty double z\n"
         "property int scalar_intensity\nproperty list uchar int extra\nelement face 1\n"
         "property list uchar int vertex_indices\nend_header\n");
  b.Put(std::uint8_t{2}, big).Put(1.f, big).Put(2.f, big).Put(std::uint16_t{7}, big);
  b.Put(std::uint8_t{0}, big).Put(std::uint16_t{8}, big);
  for (int i = 0; i < 3; ++i) {
    b.Put(1.5 * i, big).Put(std::int16_t{-1}, big).Put(-2.0 * i, big).Put(0.25 * i, big).Put(std::int32_t{100 + i}, big);
    b.Put(std::uint8_t(i), big);
    for (int k = 0; k < i; ++k) b.Put(std::int32_t{k}, big);
  }
  b.Put(std::uint8_t{3}, big).Put(std::int32_t{0}, big).Put(std::int32_t{1}, big).Put(std::int32_t{2}, big);
  return b.s;
}

TEST(Ply, ReadsBinaryBothEndiansWithListsAndOtherElements) {
  TempDir dir;
  for (bool big : {false, true}) {
    WriteFile(dir / "b.ply", BinaryPly(big));
    auto c = ReadPly(dir / "b.ply");
    ASSERT_TRUE(c.ok()) << c.status().ToString();
    ASSERT_EQ(c->size(), 3u);
    EXPECT_EQ(c->points[2], Eigen::Vector3f(3.f, -4.f, 0.5f));
    EXPECT_EQ(c->intensity, (std::vector<float>{100, 101, 102}));
  }
}

TEST(Ply, TruncatedAndAbsurdFilesFail) {
  TempDir dir;
  const std::string good = BinaryPly(false);
  const size_t faces = 1 + 3 * 4;  // cutting into the trailing faces is harmless (never read)
  ExpectTruncationsFail(good, dir / "t.ply", [](const auto& p) { return ReadPly(p); }, good.size() - faces);
  WriteFile(dir / "huge.ply", BinaryPly(false, "1000000000000"));
  const Status s = ReadPly(dir / "huge.ply").status();
  EXPECT_EQ(s.code(), StatusCode::kDataLoss);
  EXPECT_NE(s.message().find("1000000000000 vertices"), std::string::npos) << s.message();
  WriteFile(dir / "huge_ascii.ply", "ply\nformat ascii 1.0\nelement vertex 999999999999\nproperty float x\n"
                                    "property float y\nproperty float z\nend_header\n1 2 3\n");
  EXPECT_EQ(ReadPly(dir / "huge_ascii.ply").status().code(), StatusCode::kDataLoss);
  WriteFile(dir / "huge_before.ply", "ply\nformat binary_little_endian 1.0\nelement junk 99999999999\n"
                                     "property list uint uchar v\nelement vertex 1\nproperty float x\n"
                                     "property float y\nproperty float z\nend_header\n\xff\xff\xff\x7f");
  EXPECT_EQ(ReadPly(dir / "huge_before.ply").status().code(), StatusCode::kDataLoss);
  PointCloud cloud = RandomCloud(30, true, 5);
  ASSERT_TRUE(WritePly(dir / "a.ply", cloud, PlyEncoding::kAscii).ok());
  const std::string ascii = test::ReadFile(dir / "a.ply");
  ExpectTruncationsFail(ascii, dir / "ta.ply", [](const auto& p) { return ReadPly(p); }, LastLineStart(ascii) + 1);
}

TEST(Ply, BadHeadersAndValuesNameTheProblem) {
  TempDir dir;
  const auto expect = [&](const std::string& text, const std::string& needle) {
    WriteFile(dir / "h.ply", text);
    const Status s = ReadPly(dir / "h.ply").status();
    EXPECT_FALSE(s.ok()) << text;
    EXPECT_NE(s.message().find(needle), std::string::npos) << s.message();
  };
  const std::string xyz = "property float x\nproperty float y\nproperty float z\n";
  expect("PLY\n", "no 'ply' magic");
  expect("ply\nformat ascii 1.0\nelement vertex 1\n" + xyz, "no end_header");
  expect("ply\nformat binary_middle_endian 1.0\nelement vertex 1\n" + xyz + "end_header\n", "unsupported PLY format");
  expect("ply\nelement vertex 1\n" + xyz + "end_header\n", "no format line");
  expect("ply\nformat ascii 1.0\nelement face 1\nproperty list uchar int v\nend_header\n3 0 1 2\n", "no 'vertex' element");
  expect("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nend_header\n1 2\n", "lacks x, y or z");
  expect("ply\nformat ascii 1.0\nelement vertex 1\nproperty float128 x\nend_header\n", "unknown property type 'float128'");
  expect("ply\nformat ascii 1.0\nproperty float x\nend_header\n", "property before any element");
  expect("ply\nformat ascii 1.0\nelement vertex 2\n" + xyz + "end_header\n1 2 3\n4 five 6\n",
         "h.ply:9: vertex 1 of 2, property 'y': not a number 'five'");
  expect("ply\nformat ascii 1.0\nelement vertex 2\n" + xyz + "end_header\n1 2 3\n4 5\n", "truncated");
}

TEST(Ply, SurvivesGarbage) {
  TempDir dir;
  ExpectSurvivesGarbage(BinaryPly(true), dir / "x.ply", [](const auto& p) { return ReadPly(p); });
  ASSERT_TRUE(WritePly(dir / "a.ply", RandomCloud(20, true, 9), PlyEncoding::kAscii).ok());
  ExpectSurvivesGarbage(test::ReadFile(dir / "a.ply"), dir / "y.ply", [](const auto& p) { return ReadPly(p); });
}

// ---------------------------------------------------------------- KITTI .bin

TEST(KittiBin, RoundTripAndNonFinite) {
  TempDir dir;
  PointCloud cloud = RandomCloud(100, true, 4);
  ASSERT_TRUE(WriteKittiBin(dir / "c.bin", cloud).ok());
  EXPECT_EQ(std::filesystem::file_size(dir / "c.bin"), 1600u);
  auto back = ReadKittiBin(dir / "c.bin");
  ASSERT_TRUE(back.ok());
  ExpectSameCloud(*back, cloud);
  cloud.points[5].y() = std::nanf("");
  ASSERT_TRUE(WriteKittiBin(dir / "n.bin", cloud).ok());
  CloudReadInfo info;
  back = ReadKittiBin(dir / "n.bin", &info);
  ASSERT_TRUE(back.ok());
  EXPECT_EQ(back->size(), 99u);
  EXPECT_EQ(info.dropped_non_finite, 1u);
  PointCloud no_i = RandomCloud(2, false, 1);
  ASSERT_TRUE(WriteKittiBin(dir / "z.bin", no_i).ok());
  back = ReadKittiBin(dir / "z.bin");
  ASSERT_TRUE(back.ok());
  EXPECT_EQ(back->intensity, (std::vector<float>{0.f, 0.f}));
}

TEST(KittiBin, SizeMustBeMultipleOf16) {
  TempDir dir;
  WriteFile(dir / "odd.bin", std::string(17, '\0'));
  const Status s = ReadKittiBin(dir / "odd.bin").status();
  EXPECT_EQ(s.code(), StatusCode::kDataLoss);
  EXPECT_NE(s.message().find("size 17 bytes is not a multiple of 16"), std::string::npos) << s.message();
  WriteFile(dir / "empty.bin", "");
  auto e = ReadKittiBin(dir / "empty.bin");
  ASSERT_TRUE(e.ok());
  EXPECT_TRUE(e->empty());
  for (size_t n : {1, 15, 31, 33}) {
    WriteFile(dir / "t.bin", test::RandomBytes(n, 1));
    EXPECT_FALSE(ReadKittiBin(dir / "t.bin").ok()) << n;
  }
  EXPECT_EQ(ReadKittiBin(dir / "missing.bin").status().code(), StatusCode::kNotFound);
}

// ---------------------------------------------------------------- dispatch

TEST(PointCloudDispatch, ByExtension) {
  TempDir dir;
  const PointCloud cloud = RandomCloud(20, true, 8);
  for (const char* name : {"a.pcd", "a.ply", "a.bin", "A.PCD"}) {
    ASSERT_TRUE(WritePointCloud(dir / name, cloud).ok()) << name;
    auto back = ReadPointCloud(dir / name);
    ASSERT_TRUE(back.ok()) << name << ": " << back.status().ToString();
    ExpectSameCloud(*back, cloud);
  }
  EXPECT_EQ(ReadPointCloud(dir / "a.xyz").status().code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(WritePointCloud(dir / "a.las", cloud).code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(ReadPointCloud(dir / "none.pcd").status().code(), StatusCode::kNotFound);
  EXPECT_EQ(ReadPointCloud(dir.path()).status().code(), StatusCode::kInvalidArgument);  // a directory
}

}  // namespace
}  // namespace vlma
