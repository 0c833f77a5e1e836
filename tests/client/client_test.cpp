// Tests of the vlma client's pure parts (client/upload_archive.h over server/tar.h,
// checksums.h, remote_args.h, format.h, progress.h) and of the vlma binary's usage exit
// codes (no server needed).
#include <sys/wait.h>
#include <unistd.h>

#include <atomic>
#include <cstdio>
#include <cstdlib>
#include <functional>
#include <filesystem>
#include <fstream>
#include <map>
#include <random>
#include <sstream>
#include <string>

#include <gtest/gtest.h>

#include "client/checksums.h"
#include "client/format.h"
#include "client/progress.h"
#include "client/remote_args.h"
#include "client/upload_archive.h"
#include "server/tar.h"

namespace vlma::cli {
namespace {

namespace fs = std::filesystem;

class TempDir {
 public:
  TempDir() {
    static std::atomic<int> counter{0};
    path_ = fs::temp_directory_path() /
            ("vlma_client_" + std::to_string(::getpid()) + "_" + std::to_string(counter++));
    fs::remove_all(path_);
    fs::create_directories(path_);
  }
  ~TempDir() {
    std::error_code ec;
    fs::remove_all(path_, ec);
  }
  const fs::path& path() const { return path_; }

 private:
  fs::path path_;
};

void WriteFile(const fs::path& p, const std::string& bytes) {
  fs::create_directories(p.parent_path());
  std::ofstream(p, std::ios::binary) << bytes;
}

std::string RandomBytes(std::size_t n, unsigned seed) {
  std::mt19937 rng(seed);
  std::string s(n, '\0');
  for (char& c : s) c = static_cast<char>(rng() & 0xff);
  return s;
}

// --- a tiny ustar reader, independent of the writer ------------------------------------

struct ParsedEntry {
  char type = 0;
  std::string data;
  unsigned mode = 0;
};

std::uint64_t Octal(const std::string& block, std::size_t at, std::size_t len) {
  std::uint64_t v = 0;
  for (std::size_t i = at; i < at + len && block[i] >= '0' && block[i] <= '7'; ++i) v = v * 8 + (block[i] - '0');
  return v;
}

std::string CString(const std::string& block, std::size_t at, std::size_t len) {
  const std::string f = block.substr(at, len);
  return f.substr(0, f.find('\0'));
}

/// Parses a whole archive; fails the test on a malformed header.
std::map<std::string, ParsedEntry> ParseTar(const std::string& tar) {
  std::map<std::string, ParsedEntry> out;
  EXPECT_EQ(tar.size() % 512, 0u);
  std::size_t pos = 0;
  while (pos + 512 <= tar.size()) {
    const std::string h = tar.substr(pos, 512);
    if (h == std::string(512, '\0')) {
      EXPECT_EQ(tar.substr(pos), std::string(1024, '\0')) << "archive must end with two zero blocks";
      return out;
    }
    EXPECT_EQ(h.substr(257, 6), std::string("ustar\0", 6));
    EXPECT_EQ(h.substr(263, 2), "00");
    unsigned sum = 0;
    for (std::size_t i = 0; i < 512; ++i) sum += (i >= 148 && i < 156) ? ' ' : static_cast<unsigned char>(h[i]);
    EXPECT_EQ(Octal(h, 148, 8), sum) << "checksum of the header at " << pos;
    const std::string prefix = CString(h, 345, 155);
    const std::string name = (prefix.empty() ? "" : prefix + "/") + CString(h, 0, 100);
    const std::uint64_t size = Octal(h, 124, 12);
    ParsedEntry e{h[156], tar.substr(pos + 512, size), static_cast<unsigned>(Octal(h, 100, 8))};
    out[name] = e;
    pos += 512 + (size + 511) / 512 * 512;
  }
  ADD_FAILURE() << "archive without end blocks";
  return out;
}

/// A folder in the session layout the server accepts, with entries that exercise the
/// format: an empty file, a file of exactly one block, a name that needs the ustar prefix.
fs::path MakeSession(const fs::path& root) {
  const fs::path dir = root / "session_a";
  WriteFile(dir / "trajectory.tum", "1 0 0 0 0 0 0 1\n");
  WriteFile(dir / "calibration.yaml", "");
  WriteFile(dir / "images" / "1000.png", RandomBytes(512, 1));
  WriteFile(dir / "images" / (std::string(95, '7') + ".png"), "long");  // 106 bytes with "images/"
  WriteFile(dir / "scans" / "1000.bin", RandomBytes(70001, 2));
  return dir;
}

/// The upload protocol's server side in memory: keeps contiguous bytes, skips bytes it
/// already has, refuses offsets beyond what it has.
struct FakeServer {
  std::string bytes;
  std::vector<std::uint64_t> offsets;  // of every chunk received
  std::size_t max_chunk = 0;
  Result<std::uint64_t> operator()(std::uint64_t offset, std::span<const char> data) {
    offsets.push_back(offset);
    if (max_chunk && data.size() > max_chunk) return InvalidArgument("chunk too big");
    if (offset > bytes.size()) return OutOfRange("offset beyond received_bytes");
    if (offset + data.size() > bytes.size()) bytes.append(data.data() + (bytes.size() - offset), offset + data.size() - bytes.size());
    return static_cast<std::uint64_t>(bytes.size());
  }
};

std::string ArchiveOf(const fs::path& dir, std::size_t chunk = 1000) {
  auto d = DigestArchive(dir);
  EXPECT_TRUE(d.ok()) << d.status().ToString();
  FakeServer server;
  const Status st = SendArchive(dir, d.ok() ? d->bytes : 0, 0, chunk, std::ref(server));
  EXPECT_TRUE(st.ok()) << st.ToString();
  return server.bytes;
}

TEST(UploadArchive, RoundTripThroughAnIndependentReader) {
  TempDir tmp;
  const fs::path dir = MakeSession(tmp.path());
  auto d = DigestArchive(dir);
  ASSERT_TRUE(d.ok()) << d.status().ToString();
  const std::string tar = ArchiveOf(dir);
  EXPECT_EQ(tar.size(), d->bytes);
  EXPECT_EQ(EstimateArchiveBytes(dir), d->bytes);
  Sha256 sha;
  sha.Update(tar);
  EXPECT_EQ(sha.HexDigest(), d->sha256);

  const auto entries = ParseTar(tar);
  std::size_t files = 0, dirs = 0;
  for (const auto& p : fs::recursive_directory_iterator(dir)) {
    const std::string rel = fs::relative(p.path(), dir).generic_string();
    if (p.is_directory()) {
      ++dirs;
      ASSERT_TRUE(entries.count(rel + "/")) << rel;
      EXPECT_EQ(entries.at(rel + "/").type, '5');
      continue;
    }
    ++files;
    ASSERT_TRUE(entries.count(rel)) << rel;  // relative names, no folder prefix
    EXPECT_EQ(entries.at(rel).type, '0');
    std::ifstream f(p.path(), std::ios::binary);
    const std::string bytes((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
    EXPECT_EQ(entries.at(rel).data, bytes) << rel;
  }
  EXPECT_EQ(files, 5u);
  EXPECT_EQ(dirs, 2u);
  EXPECT_EQ(entries.size(), files + dirs);
}

TEST(UploadArchive, ChunksResumeAndDeterminism) {
  TempDir tmp;
  const fs::path dir = MakeSession(tmp.path());
  const std::string full = ArchiveOf(dir, 4096);
  EXPECT_EQ(ArchiveOf(dir, 777), full);  // same bytes on every pass, any chunking
  for (const std::uint64_t at : {std::uint64_t{1}, std::uint64_t{512}, std::uint64_t{5000}, std::uint64_t{full.size() - 1}}) {
    FakeServer server;
    server.bytes = full.substr(0, at);  // what an interrupted upload left
    server.max_chunk = 4096;
    ASSERT_TRUE(SendArchive(dir, full.size(), at, 4096, std::ref(server)).ok());
    EXPECT_EQ(server.bytes, full) << "resumed at " << at;
    ASSERT_FALSE(server.offsets.empty());
    EXPECT_EQ(server.offsets.front(), at);
  }
  FakeServer done;
  done.bytes = full;
  EXPECT_TRUE(SendArchive(dir, full.size(), full.size(), 4096, std::ref(done)).ok());
  EXPECT_TRUE(done.offsets.empty());
}

TEST(UploadArchive, FollowsTheServersOffset) {
  TempDir tmp;
  const fs::path dir = MakeSession(tmp.path());
  const std::string full = ArchiveOf(dir);
  // The server loses bytes once (restart from an earlier offset), keeps half a chunk
  // once, and once reports bytes it already had (skip ahead).
  FakeServer inner;
  int call = 0;
  auto flaky = [&](std::uint64_t offset, std::span<const char> data) -> Result<std::uint64_t> {
    ++call;
    if (call == 5) {
      inner.bytes.resize(1500);
      return std::uint64_t{1500};
    }
    if (call == 9) return inner(offset, data.first(data.size() / 2));
    if (call == 12) {
      auto r = inner(offset, data);
      if (!r.ok()) return r;
      inner.bytes = full.substr(0, *r + 3000);
      return static_cast<std::uint64_t>(inner.bytes.size());
    }
    return inner(offset, data);
  };
  const Status st = SendArchive(dir, full.size(), 0, 1000, flaky);
  ASSERT_TRUE(st.ok()) << st.ToString();
  EXPECT_EQ(inner.bytes, full);
}

TEST(UploadArchive, SenderErrorsStopThePass) {
  TempDir tmp;
  const fs::path dir = MakeSession(tmp.path());
  auto d = DigestArchive(dir);
  ASSERT_TRUE(d.ok());
  int calls = 0;
  const Status st = SendArchive(dir, d->bytes, 0, 1000, [&](std::uint64_t, std::span<const char>) -> Result<std::uint64_t> {
    ++calls;
    return Status(StatusCode::kUnavailable, "network down");
  });
  EXPECT_EQ(st.code(), StatusCode::kUnavailable);
  EXPECT_EQ(calls, 1);
}

TEST(UploadArchive, DetectsAFolderChangedBetweenPasses) {
  TempDir tmp;
  const fs::path dir = MakeSession(tmp.path());
  auto d = DigestArchive(dir);
  ASSERT_TRUE(d.ok());
  WriteFile(dir / "scans" / "2000.bin", RandomBytes(3000, 4));
  FakeServer server;
  const Status st = SendArchive(dir, d->bytes, 0, 1000, std::ref(server));
  EXPECT_EQ(st.code(), StatusCode::kFailedPrecondition);
  EXPECT_NE(st.message().find("changed since its checksum"), std::string::npos) << st.message();
}

TEST(UploadArchive, GnuTarExtractsIt) {
  if (std::system("tar --version > /dev/null 2>&1") != 0) GTEST_SKIP() << "tar not installed";
  TempDir tmp;
  const fs::path dir = MakeSession(tmp.path());
  const fs::path file = tmp.path() / "s.tar";
  std::ofstream(file, std::ios::binary) << ArchiveOf(dir);
  const fs::path out = tmp.path() / "x";
  fs::create_directories(out);
  const fs::path err = tmp.path() / "err";
  const std::string cmd = "tar -xf '" + file.string() + "' -C '" + out.string() + "' 2> '" + err.string() + "'";
  ASSERT_EQ(std::system(cmd.c_str()), 0) << "tar -xf failed";
  std::ifstream e(err);
  EXPECT_EQ(std::string((std::istreambuf_iterator<char>(e)), std::istreambuf_iterator<char>()), "");
  EXPECT_EQ(std::system(("diff -r '" + dir.string() + "' '" + out.string() + "' > /dev/null").c_str()), 0)
      << "extracted tree differs from the session folder";
}

TEST(UploadArchive, TheServersReaderAcceptsIt) {
  TempDir tmp;
  const fs::path dir = MakeSession(tmp.path());
  const fs::path file = tmp.path() / "s.tar";
  std::ofstream(file, std::ios::binary) << ArchiveOf(dir);
  auto stats = server::ExtractTar(file, tmp.path() / "unpacked");  // default: session layout policy
  ASSERT_TRUE(stats.ok()) << stats.status().ToString();
  EXPECT_EQ(stats->files, 5u);
}

TEST(UploadArchive, CheckSessionFolder) {
  TempDir tmp;
  const fs::path dir = MakeSession(tmp.path());
  EXPECT_TRUE(CheckSessionFolder(dir).ok());
  EXPECT_EQ(CheckSessionFolder(tmp.path() / "nope").code(), StatusCode::kNotFound);
  WriteFile(dir / "notes.txt", "x");
  WriteFile(dir / "images" / "sub" / "1.png", "x");
  const Status st = CheckSessionFolder(dir);
  ASSERT_FALSE(st.ok());
  EXPECT_NE(st.message().find("notes.txt"), std::string::npos) << st.message();
  EXPECT_NE(st.message().find("images/sub/"), std::string::npos) << st.message();
  fs::remove(dir / "trajectory.tum");
  EXPECT_NE(CheckSessionFolder(dir).message().find("no trajectory.tum"), std::string::npos);
}

TEST(UploadArchive, RefusesFilesAbove8GiB) {
  TempDir tmp;
  const fs::path dir = MakeSession(tmp.path());
  const fs::path big = dir / "scans" / "huge.bin";
  WriteFile(big, "");
  std::error_code ec;
  fs::resize_file(big, (std::uint64_t{8} << 30), ec);  // sparse: no disk space used
  if (ec) GTEST_SKIP() << "cannot create a sparse 8 GiB file here: " << ec.message();
  auto d = DigestArchive(dir, [](std::uint64_t done) {
    if (done > (std::uint64_t{1} << 20)) FAIL() << "wrote data before refusing the file";
  });
  ASSERT_FALSE(d.ok());
  EXPECT_NE(d.status().message().find("8 GiB"), std::string::npos) << d.status().message();
  EXPECT_NE(d.status().message().find("huge.bin"), std::string::npos) << d.status().message();
}

TEST(UploadArchive, RefusesSymlinks) {
  TempDir tmp;
  const fs::path dir = MakeSession(tmp.path());
  fs::create_symlink(dir / "trajectory.tum", dir / "ground_truth.tum");
  auto d = DigestArchive(dir);
  ASSERT_FALSE(d.ok());
  EXPECT_NE(d.status().message().find("symbolic link"), std::string::npos) << d.status().message();
}

TEST(Checksums, KnownVectors) {
  const std::string check = "123456789";
  EXPECT_EQ(Crc32(check), 0xCBF43926u);
  EXPECT_EQ(Crc32(std::string()), 0u);
  Sha256 sha;
  sha.Update(std::string("abc"));
  EXPECT_EQ(sha.HexDigest(), "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
  sha.Update(std::string("ab"));
  sha.Update(std::string("c"));  // incremental, after a reset
  EXPECT_EQ(sha.HexDigest(), "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
}

// --- arguments ------------------------------------------------------------------------

using Args = std::vector<std::string>;

TEST(RemoteArgs, HistoryAt) {
  auto ok = ParseHistoryArgs({"--asset", "bridge", "--at", "1.5,-2,3e1", "--radius", "2"});
  ASSERT_TRUE(ok.ok()) << ok.status().ToString();
  ASSERT_TRUE(ok->at.has_value());
  EXPECT_DOUBLE_EQ(ok->at->x, 1.5);
  EXPECT_DOUBLE_EQ(ok->at->y, -2);
  EXPECT_DOUBLE_EQ(ok->at->z, 30);
  EXPECT_DOUBLE_EQ(ok->radius_m, 2);
  for (const std::string bad : {"1,2", "1,2,3,4", "a,b,c", "1,,3", "1,2,nan", "", "1,2,3,"}) {
    auto r = ParseHistoryArgs({"--asset", "bridge", "--at", bad});
    ASSERT_FALSE(r.ok()) << "'" << bad << "' accepted";
    EXPECT_EQ(r.status().code(), StatusCode::kInvalidArgument);
    EXPECT_NE(r.status().message().find("--at expects X,Y,Z"), std::string::npos) << r.status().message();
  }
  EXPECT_FALSE(ParseHistoryArgs({"--asset", "bridge", "--at", "1,2,3", "--radius", "0"}).ok());
  EXPECT_FALSE(ParseHistoryArgs({"--asset", "bridge", "--radius", "3"}).ok());  // --radius without --at
}

TEST(RemoteArgs, MissingAsset) {
  for (const Args& a : {Args{}, Args{"--at", "1,2,3"}}) {
    auto r = ParseHistoryArgs(a);
    ASSERT_FALSE(r.ok());
    EXPECT_EQ(r.status().message(), "--asset is required");
  }
  EXPECT_EQ(ParseSessionsArgs({}).status().message(), "--asset is required");
  EXPECT_EQ(ParseUploadArgs({"dir"}).status().message(), "--asset is required");
  EXPECT_EQ(ParseUploadArgs({"--asset", "a"}).status().message(), "SESSION_DIR is required");
  EXPECT_NE(ParseSessionsArgs({"--asset", "Bad Name"}).status().message().find("bad asset name"), std::string::npos);
}

TEST(RemoteArgs, UploadDefaultsTheSessionNameToTheFolder) {
  auto a = ParseUploadArgs({"/data/runs/2024-05-01/", "--asset", "bridge"});
  ASSERT_TRUE(a.ok());
  EXPECT_EQ(a->session_name, "2024-05-01");
  auto b = ParseUploadArgs({"x", "--asset", "bridge", "--name", "first"});
  ASSERT_TRUE(b.ok());
  EXPECT_EQ(b->session_name, "first");
}

TEST(RemoteArgs, AlignExportJobs) {
  auto a = ParseAlignArgs({"12", "--method", "lma", "--reference", "3,4", "--no-wait"});
  ASSERT_TRUE(a.ok()) << a.status().ToString();
  EXPECT_EQ(a->session_id, 12);
  EXPECT_EQ(a->references, (std::vector<std::int64_t>{3, 4}));
  EXPECT_TRUE(a->no_wait);
  EXPECT_FALSE(ParseAlignArgs({"x"}).ok());
  EXPECT_FALSE(ParseAlignArgs({"0"}).ok());
  EXPECT_FALSE(ParseAlignArgs({"1", "--method", "magic"}).ok());
  EXPECT_EQ(ParseAlignArgs({"1", "--bogus"}).status().message(), "The following argument was not expected: --bogus");

  auto e = ParseExportArgs({"trajectory", "7", "--frame", "session:3", "--out", "t.tum"});
  ASSERT_TRUE(e.ok()) << e.status().ToString();
  EXPECT_EQ(e->frame, "session:3");
  EXPECT_FALSE(ParseExportArgs({"trajectory", "7", "--frame", "world", "--out", "t"}).ok());
  EXPECT_FALSE(ParseExportArgs({"trajectory", "7", "--frame", "session:x", "--out", "t"}).ok());
  EXPECT_FALSE(ParseExportArgs({"trajectory", "7"}).ok());  // --out missing
  EXPECT_FALSE(ParseExportArgs({"trajectory", "7", "--out", "t", "--voxel", "0.1"}).ok());
  EXPECT_FALSE(ParseExportArgs({"map", "7", "--out", "m.ply", "--voxel", "-1"}).ok());
  EXPECT_TRUE(ParseExportArgs({"map", "7", "--out", "m.ply", "--voxel", "0.05"}).ok());
  EXPECT_FALSE(ParseExportArgs({"mesh", "7", "--out", "m"}).ok());

  EXPECT_EQ(ParseJobsArgs({}).value().session_id, 0);
  EXPECT_EQ(ParseJobsArgs({"--session", "5"}).value().session_id, 5);
  EXPECT_FALSE(ParseJobsArgs({"--session", "-5"}).ok());
}

TEST(RemoteArgs, AssetNames) {
  for (const std::string good : {"bridge-a12", "a", "0lab", "x.y_z"}) EXPECT_TRUE(ValidateAssetName(good).ok()) << good;
  for (const std::string& bad : std::vector<std::string>{"", "Bridge", "-a", ".a", "a b", std::string(65, 'a')}) {
    EXPECT_FALSE(ValidateAssetName(bad).ok()) << bad;
  }
}

TEST(RemoteArgs, RemoteOptions) {
  auto g = ParseRemoteOptions({"--json", "--server", "h:1", "--timeout", "5"});
  ASSERT_TRUE(g.ok()) << g.status().ToString();
  EXPECT_TRUE(g->json);
  EXPECT_EQ(g->server, "h:1");
  EXPECT_DOUBLE_EQ(g->timeout_s, 5);
  EXPECT_FALSE(ParseRemoteOptions({"--timeout", "-1"}).ok());
  EXPECT_FALSE(ParseRemoteOptions({"--timeout", "0"}).ok());
  EXPECT_EQ(ParseRemoteOptions({"--timeout", "abc"}).status().message(), "Could not convert: --timeout = abc");
  EXPECT_EQ(ParseRemoteOptions({"--server"}).status().message(), "--server: 1 required TEXT missing");
  auto d = ParseRemoteOptions({});
  ASSERT_TRUE(d.ok());
  EXPECT_FALSE(d->server.empty());  // $VLMA_SERVER or 127.0.0.1:50051
}

TEST(RemoteArgs, TokenFromFileOrEnvironment) {
  TempDir tmp;
  ::unsetenv("VLMA_TOKEN");
  ::unsetenv("VLMA_TLS_CA");
  auto none = ParseRemoteOptions({});
  ASSERT_TRUE(none.ok()) << none.status().ToString();
  EXPECT_TRUE(none->token.empty());
  EXPECT_TRUE(none->tls_ca_pem.empty()) << "no CA: plaintext";
  const fs::path file = tmp.path() / "token";
  std::ofstream(file) << "  vlma_secret-1\n\n";
  auto f = ParseRemoteOptions({"--token-file", file.string()});
  ASSERT_TRUE(f.ok()) << f.status().ToString();
  EXPECT_EQ(f->token, "vlma_secret-1") << "surrounding whitespace dropped";
  ::setenv("VLMA_TOKEN", "vlma_from_env", 1);
  EXPECT_EQ(ParseRemoteOptions({})->token, "vlma_from_env");
  EXPECT_EQ(ParseRemoteOptions({"--token-file", file.string()})->token, "vlma_secret-1") << "the flag wins";
  ::setenv("VLMA_TOKEN", "two words", 1);
  const Status spaced = ParseRemoteOptions({}).status();
  EXPECT_NE(spaced.message().find("$VLMA_TOKEN does not hold a token"), std::string::npos) << spaced.message();
  EXPECT_EQ(spaced.message().find("two words"), std::string::npos) << "a token is never echoed";
  ::unsetenv("VLMA_TOKEN");
  const Status missing = ParseRemoteOptions({"--token-file", (tmp.path() / "nope").string()}).status();
  EXPECT_NE(missing.message().find("--token-file: no such file"), std::string::npos) << missing.message();
  std::ofstream(tmp.path() / "empty");
  EXPECT_NE(ParseRemoteOptions({"--token-file", (tmp.path() / "empty").string()}).status().message().find("is empty"),
            std::string::npos);
  std::ofstream(tmp.path() / "ctl") << "vlma_a\r\nX-Injected: 1";
  EXPECT_FALSE(ParseRemoteOptions({"--token-file", (tmp.path() / "ctl").string()}).ok()) << "no header injection";
}

TEST(RemoteArgs, TlsOptions) {
  TempDir tmp;
  ::unsetenv("VLMA_TLS_CA");
  const fs::path ca = tmp.path() / "ca.pem";
  std::ofstream(ca) << "-----BEGIN CERTIFICATE-----\nMIIB\n-----END CERTIFICATE-----\n";
  auto t = ParseRemoteOptions({"--tls-ca", ca.string()});
  ASSERT_TRUE(t.ok()) << t.status().ToString();
  EXPECT_NE(t->tls_ca_pem.find("BEGIN CERTIFICATE"), std::string::npos);
  ::setenv("VLMA_TLS_CA", ca.string().c_str(), 1);
  EXPECT_FALSE(ParseRemoteOptions({})->tls_ca_pem.empty()) << "$VLMA_TLS_CA";
  ::unsetenv("VLMA_TLS_CA");
  std::ofstream(tmp.path() / "junk.pem") << "not a certificate";
  EXPECT_NE(ParseRemoteOptions({"--tls-ca", (tmp.path() / "junk.pem").string()}).status().message().find(
                "holds no PEM certificate"),
            std::string::npos);
  EXPECT_NE(ParseRemoteOptions({"--tls-cert", ca.string()}).status().message().find("go together"), std::string::npos);
  EXPECT_NE(ParseRemoteOptions({"--tls-cert", ca.string(), "--tls-key", ca.string()}).status().message().find(
                "need --tls-ca"),
            std::string::npos);
}

TEST(RemoteArgs, AuditAndTokens) {
  auto a = ParseAuditArgs({"--asset", "bridge", "--limit", "5"});
  ASSERT_TRUE(a.ok()) << a.status().ToString();
  EXPECT_EQ(a->asset, "bridge");
  EXPECT_EQ(a->limit, 5);
  EXPECT_FALSE(ParseAuditArgs({"--limit", "0"}).ok());
  EXPECT_FALSE(ParseAuditArgs({"--asset", "Bad Name"}).ok());
  auto c = ParseTokenArgs({"create", "--name", "ci", "--role", "uploader", "--assets", "a,b", "--expires", "12h"});
  ASSERT_TRUE(c.ok()) << c.status().ToString();
  EXPECT_EQ(c->action, "create");
  EXPECT_EQ(c->assets, (std::vector<std::string>{"a", "b"}));
  EXPECT_EQ(c->ttl_seconds, 12 * 3600);
  EXPECT_EQ(ParseTokenArgs({"create", "--name", "x", "--role", "root"}).status().message(),
            "--role must be reader, uploader or admin, got 'root'");
  EXPECT_EQ(ParseTokenArgs({"list"})->action, "list");
  auto r = ParseTokenArgs({"revoke", "ci"});
  ASSERT_TRUE(r.ok());
  EXPECT_EQ(r->action, "revoke");
  EXPECT_EQ(r->name, "ci");
  EXPECT_FALSE(ParseTokenArgs({}).ok()) << "token needs an action";
  EXPECT_EQ(*ParseLifetime("90d"), 90 * 86400);
  EXPECT_EQ(*ParseLifetime("never"), 0);
  for (const char* bad : {"", "0d", "-1d", "10", "5y", "1.5h", "99999999999999d"}) {
    EXPECT_FALSE(ParseLifetime(bad).ok()) << bad;
  }
}

TEST(RemoteArgs, ParseErrorsNameTheFlag) {
  EXPECT_EQ(ParseJobsArgs({"--session"}).status().message(), "--session: 1 required TEXT missing");
  EXPECT_NE(ParseJobsArgs({"--session", "x"}).status().message().find("--session must be a positive integer id"),
            std::string::npos);
  EXPECT_EQ(ParseHistoryArgs({"--asset", "a", "--at", "1,2,3", "--radius", "far"}).status().message(),
            "Could not convert: --radius = far");
  EXPECT_EQ(ParseCreateAssetArgs({"a", "b"}).status().message(), "The following argument was not expected: b");
  EXPECT_EQ(ParseExportArgs({"map", "7", "--out", "m.ply", "--voxel", "-1"}).status().message(),
            "--voxel must be > 0 metres, got -1.000000");
  EXPECT_EQ(ParseExportArgs({"map", "x", "--out", "m.ply"}).status().message(), "Could not convert: SESSION_ID = x");
}

// --- formatting -----------------------------------------------------------------------

TEST(Format, TableAlignsColumns) {
  Table t({{"ID", true}, {"NAME"}, {"STATE"}});
  t.AddRow({"7", "session_000", "root"});
  t.AddRow({"12", "s1", ""});
  t.AddRow({"3"});
  EXPECT_EQ(t.ToString(),
            "ID  NAME         STATE\n"
            " 7  session_000  root\n"
            "12  s1\n"
            " 3\n");
  EXPECT_EQ(t.rows(), 3u);
}

TEST(Format, Values) {
  EXPECT_EQ(FormatBytes(0), "0 B");
  EXPECT_EQ(FormatBytes(999), "999 B");
  EXPECT_EQ(FormatBytes(1500), "1.50 KB");
  EXPECT_EQ(FormatBytes(12'345'678), "12.3 MB");
  EXPECT_EQ(FormatBytes(2'100'000'000), "2.10 GB");
  EXPECT_EQ(FormatDuration(7), "0:07");
  EXPECT_EQ(FormatDuration(754), "12:34");
  EXPECT_EQ(FormatDuration(3723), "1:02:03");
  EXPECT_EQ(FormatDuration(-1), "-");
  EXPECT_EQ(FormatUtc(0), "-");
  EXPECT_EQ(FormatUtc(1714558953), "2024-05-01 10:22:33");
  EXPECT_EQ(FormatStamp(1714558953123456789), "1714558953.123");
  EXPECT_EQ(FormatStamp(-1500000), "-0.002");
  EXPECT_EQ(ShortEnumName("SESSION_STATE_NO_OVERLAP", "SESSION_STATE_"), "no_overlap");
}

TEST(Format, PrintableEscapesTerminalControls) {
  EXPECT_EQ(Printable("Bridge 7 (south) \xc3\xa9t\xc3\xa9"), "Bridge 7 (south) \xc3\xa9t\xc3\xa9") << "UTF-8 kept";
  EXPECT_EQ(Printable("\x1b]0;pwned\x07\x1b[2J"), "\\x1b]0;pwned\\x07\\x1b[2J");
  EXPECT_EQ(Printable("a\rb\nc\td"), "a\\x0db\\x0ac\\x09d");
  EXPECT_EQ(Printable("\xc2\x9b" "31m"), "\\x9b31m") << "C1 CSI";
  EXPECT_EQ(Printable("abc\xe2\x80\xaetxt.exe"), "abc\\u202etxt.exe") << "bidi override";
  EXPECT_EQ(Printable("\xff\xc3"), "\\xff\\xc3") << "not UTF-8";
  EXPECT_EQ(Printable("\xc0\xaf"), "\\xc0\\xaf") << "overlong";
  EXPECT_EQ(Printable(std::string("a\0b", 3)), "a\\x00b");
  Table t({{"NAME"}});
  t.AddRow({"\x1b[31mred"});
  EXPECT_EQ(t.ToString(), "NAME\n\\x1b[31mred\n") << "tables print names escaped";
}

TEST(Format, ProgressLines) {
  EXPECT_EQ(FormatTransferLine("upload", 500'000'000, 1'000'000'000, 50e6),
            "upload  [##########..........]  50%  500 MB / 1.00 GB  50.0 MB/s  ETA 0:10");
  EXPECT_EQ(FormatTransferLine("map", 1500, 0, 0), "map  1.50 KB");
  EXPECT_EQ(FormatJobLine(3, "vpr", 25, "matching"), "job 3  vpr  [#####...............]  25%  matching");
}

// --- the binary: usage errors exit 2 before any network ---------------------------------

struct RunResult {
  int code = -1;
  std::string output;  // stdout + stderr
};

RunResult RunVlma(const std::string& args) {
  const char* bin = std::getenv("VLMA_BIN_DIR");
  const std::string exe = std::string(bin ? bin : "") + "/vlma";
  RunResult r;
  if (!bin || !fs::exists(exe)) return r;
  FILE* p = ::popen(("VLMA_SERVER= '" + exe + "' " + args + " 2>&1").c_str(), "r");
  if (!p) return r;
  char buf[4096];
  for (std::size_t n; (n = std::fread(buf, 1, sizeof buf, p)) > 0;) r.output.append(buf, n);
  const int st = ::pclose(p);
  r.code = WIFEXITED(st) ? WEXITSTATUS(st) : -1;
  return r;
}

#define SKIP_WITHOUT_BINARY()                                                          \
  if (!std::getenv("VLMA_BIN_DIR") || !fs::exists(std::string(std::getenv("VLMA_BIN_DIR")) + "/vlma")) \
  GTEST_SKIP() << "vlma binary not found ($VLMA_BIN_DIR)"

TEST(VlmaBinary, UsageErrorsExit2) {
  SKIP_WITHOUT_BINARY();
  RunResult r = RunVlma("history --asset bridge --at 1,2");
  EXPECT_EQ(r.code, 2) << r.output;
  EXPECT_NE(r.output.find("--at expects X,Y,Z"), std::string::npos) << r.output;
  r = RunVlma("sessions");
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.output.find("vlma sessions: --asset is required"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("vlma sessions --help"), std::string::npos) << r.output;
  r = RunVlma("upload /tmp");
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.output.find("--asset is required"), std::string::npos) << r.output;
  r = RunVlma("frobnicate");
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.output.find("frobnicate"), std::string::npos) << r.output;
  EXPECT_EQ(RunVlma("align 12 --timeout 0").code, 2);
  EXPECT_EQ(RunVlma("").code, 2);
  // The offline and remote forms of align refuse each other's options, naming them.
  r = RunVlma("align 12 --target t");
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.output.find("--target is an option of the offline align"), std::string::npos) << r.output;
  r = RunVlma("align --reference a --target b --out c --no-wait");
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.output.find("are for the remote align"), std::string::npos) << r.output;
  r = RunVlma("--json evaluate --reference a --target b --alignment c");
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.output.find("are for remote commands"), std::string::npos) << r.output;
  r = RunVlma("align --reference a --threads two");
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.output.find("--threads"), std::string::npos) << r.output;
  r = RunVlma("evaluate --reference a --target b");
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.output.find("--alignment is required"), std::string::npos) << r.output;
  r = RunVlma("plot --out f.png --bogus x.tum");
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.output.find("--bogus"), std::string::npos) << r.output;
}

TEST(VlmaBinary, HelpListsOfflineAndRemoteCommands) {
  SKIP_WITHOUT_BINARY();
  const RunResult r = RunVlma("--help");
  EXPECT_EQ(r.code, 0);
  for (const char* word : {"evaluate", "upload", "history", "export map", "create-asset", "VLMA_SERVER", "Exit codes"}) {
    EXPECT_NE(r.output.find(word), std::string::npos) << word;
  }
  for (const char* cmd : {"jobs", "align", "evaluate", "plot", "upload", "export", "history"}) {
    const RunResult h = RunVlma(std::string(cmd) + " --help");
    EXPECT_EQ(h.code, 0) << cmd;
    EXPECT_NE(h.output.find("--"), std::string::npos) << cmd << ": " << h.output;
  }
  const RunResult a = RunVlma("align --help");
  for (const char* flag : {"--reference", "--target", "--out", "--no-wait", "--server", "--registration-stride",
                           "--full-resolution-source", "--no-depth-guess", "--coarse-after-depth-guess",
                           "--point-gicp", "--lidar-where-needed"}) {
    EXPECT_NE(a.output.find(flag), std::string::npos) << flag;
  }
}

TEST(VlmaBinary, UnreachableServerExits4) {
  SKIP_WITHOUT_BINARY();
  const RunResult r = RunVlma("--server 127.0.0.1:1 assets");
  EXPECT_EQ(r.code, 4) << r.output;
  EXPECT_NE(r.output.find("cannot reach vlma-server at 127.0.0.1:1"), std::string::npos) << r.output;
}

}  // namespace
}  // namespace vlma::cli
