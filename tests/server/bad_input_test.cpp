// The bad-input table (docs/bad_inputs.md): every row of the document is one test here,
// run against the real service on loopback, and every case here is a row there. The
// document is the single source of the expected code and message: the test reads it.
#include <arpa/inet.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>

#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <map>
#include <regex>
#include <sstream>
#include <thread>

#include "client/format.h"
#include "io/image.h"
#include "server/status_map.h"
#include "service_harness.h"
#include "small_sessions.h"  // (httplib comes with server/transport.h, which tames its <resolv.h>)

#ifndef VLMA_SOURCE_DIR
#error "VLMA_SOURCE_DIR must name the source tree (tests/server/CMakeLists.txt)"
#endif

namespace vlma::server {
namespace {

using namespace testing_harness;  // NOLINT(google-build-using-namespace): the shared harness
using Clock = std::chrono::steady_clock;

constexpr const char* kAsset = "bridge";

// ---------------------------------------------------------------- the document's rows

struct Row {
  std::string id, input, code, message;
};
void PrintTo(const Row& r, std::ostream* os) { *os << r.id; }

std::string Trim(std::string s) {
  while (!s.empty() && (s.back() == ' ' || s.back() == '`')) s.pop_back();
  size_t b = 0;
  while (b < s.size() && (s[b] == ' ' || s[b] == '`')) ++b;
  return s.substr(b);
}

/// Cells of a markdown table row; "\|" is a literal bar.
std::vector<std::string> Cells(const std::string& line) {
  std::vector<std::string> cells;
  std::string cell;
  for (size_t i = 1; i < line.size(); ++i) {
    if (line[i] == '\\' && i + 1 < line.size() && line[i + 1] == '|') {
      cell += '|';
      ++i;
    } else if (line[i] == '|') {
      cells.push_back(Trim(cell));
      cell.clear();
    } else {
      cell += line[i];
    }
  }
  return cells;
}

/// Rows of docs/bad_inputs.md: lines "| `id` | input | CODE | `message` |".
const std::vector<Row>& DocRows() {
  static const std::vector<Row> rows = [] {
    std::vector<Row> out;
    std::ifstream in(std::string(VLMA_SOURCE_DIR) + "/docs/bad_inputs.md");
    std::string line;
    while (std::getline(in, line)) {
      if (line.rfind("| `", 0) != 0) continue;
      const std::vector<std::string> c = Cells(line);
      if (c.size() >= 4) out.push_back({c[0], c[1], c[2], c[3]});
    }
    return out;
  }();
  return rows;
}

// ---------------------------------------------------------------- what a case returns

struct Outcome {
  std::string code;  ///< gRPC code name, or "HTTP 413"
  std::string message;
};

Outcome Of(const grpc::Status& s) { return {GrpcCodeName(s.error_code()), s.error_message()}; }

/// A raw HTTP/1.1 exchange: what httplib::Client would never send.
std::string RawHttp(int port, const std::string& request, std::chrono::milliseconds wait = std::chrono::seconds(5)) {
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_port = htons(static_cast<std::uint16_t>(port));
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  std::string out;
  if (::connect(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) == 0) {
    (void)::send(fd, request.data(), request.size(), MSG_NOSIGNAL);
    char buf[4096];
    for (;;) {
      pollfd p{fd, POLLIN, 0};
      if (::poll(&p, 1, static_cast<int>(wait.count())) <= 0) break;
      const ssize_t n = ::recv(fd, buf, sizeof buf, 0);
      if (n <= 0) break;
      out.append(buf, static_cast<size_t>(n));
    }
  }
  ::close(fd);
  return out;
}

Outcome OfHttp(const std::string& response) {
  if (response.rfind("HTTP/1.1 ", 0) != 0) return {"no HTTP answer", response.substr(0, 200)};
  const size_t body = response.find("\r\n\r\n");
  return {"HTTP " + response.substr(9, 3), body == std::string::npos ? "" : response.substr(body + 4)};
}

// ---------------------------------------------------------------- the environment

/// One server (auth off unless a case starts its own) over a fresh data directory with the
/// asset "bridge", and a copy of a small simulated session to break.
class Env {
 public:
  Env() {
    dir_ = FreshDir("bad_input");
    Restart(NoAuth());
    EXPECT_TRUE(CreateAsset(stub(), kAsset).ok());
  }
  void Restart(ServerOptions o, TransportOptions t = Server::Loopback()) {
    server_.reset();
    server_ = Server::Start(dir_ / "data", std::move(o), std::move(t));
    ASSERT_NE(server_, nullptr);
  }
  Stub& stub() { return server_->stub(); }
  Server& server() { return *server_; }
  const fs::path& dir() const { return dir_; }

  /// A fresh copy of session_0 of the small sessions (or session_1).
  fs::path Session(int k = 0) {
    const fs::path src = SmallSessions() / ("session_" + std::to_string(k));
    const fs::path dst = dir_ / ("s" + std::to_string(copies_++));
    fs::copy(src, dst, fs::copy_options::recursive);
    return dst;
  }
  static std::string Tar(const fs::path& session) { return TarOf(session); }

  /// Uploads and commits `tar` as session `name`.
  Uploaded Upload(const std::string& tar, const std::string& name = "visit") {
    return UploadChunked(stub(), kAsset, name, tar);
  }
  Outcome Commit(const fs::path& session) { return Of(Upload(Tar(session)).status); }
  /// A tar with the entries `add` writes.
  static std::string TarWith(const std::function<void(TarWriter&)>& add) {
    std::string out;
    TarWriter w([&out](const char* d, size_t n) {
      out.append(d, n);
      return Status::Ok();
    });
    add(w);
    EXPECT_TRUE(w.Finish().ok());
    return out;
  }
  /// The session's files plus whatever `add` writes, as one tar.
  std::string SessionTarWith(const fs::path& session, const std::function<void(TarWriter&)>& add) {
    return TarWith([&](TarWriter& w) {
      for (const auto& e : fs::recursive_directory_iterator(session)) {
        const std::string rel = fs::relative(e.path(), session).generic_string();
        if (e.is_directory()) {
          EXPECT_TRUE(w.AddDirectory(rel).ok());
        } else {
          EXPECT_TRUE(w.AddFileFromDisk(rel, e.path()).ok());
        }
      }
      add(w);
    });
  }

 private:
  fs::path dir_;
  std::unique_ptr<Server> server_;
  int copies_ = 0;
};

std::vector<fs::path> Files(const fs::path& dir) {
  std::vector<fs::path> f;
  for (const auto& e : fs::directory_iterator(dir)) f.push_back(e.path());
  std::sort(f.begin(), f.end());
  return f;
}

std::string Slurp(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  return std::string((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
}

void Spit(const fs::path& p, const std::string& bytes) { std::ofstream(p, std::ios::binary | std::ios::trunc) << bytes; }

/// Replaces line `n` (1-based, counting every line) of a text file.
void SetLine(const fs::path& file, int n, const std::string& text) {
  std::istringstream in(Slurp(file));
  std::string out, l;
  for (int i = 1; std::getline(in, l); ++i) out += (i == n ? text : l) + "\n";
  Spit(file, out);
}

std::string Line(const fs::path& file, int n) {
  std::istringstream in(Slurp(file));
  std::string l;
  for (int i = 1; std::getline(in, l); ++i) {
    if (i == n) return l;
  }
  return "";
}

/// Replaces the first image by a PNG of the same size (the simulator writes JPEGs).
fs::path FirstImageAsPng(const fs::path& session) {
  const fs::path jpg = Files(session / "images").front();
  auto image = ReadImage(jpg, false);
  EXPECT_TRUE(image.ok());
  const fs::path png = fs::path(jpg).replace_extension(".png");
  EXPECT_TRUE(WriteImage(png, *image).ok());
  fs::remove(jpg);
  return png;
}

/// A REST request with a JSON body and what the server answered.
Outcome Post(Env& env, const std::string& path, const std::string& body, const std::string& extra_headers = "",
             const std::string& type = "application/json") {
  return OfHttp(RawHttp(env.server().http_port(),
                        "POST " + path + " HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: " + type +
                            "\r\nContent-Length: " + std::to_string(body.size()) + "\r\n" + extra_headers +
                            "Connection: close\r\n\r\n" + body));
}

/// A server with authentication on and tokens "admin", "reader" and "other" (admin of
/// asset "other" only); returns their secrets.
std::map<std::string, std::string> StartWithTokens(Env& env) {
  std::map<std::string, std::string> t;
  {
    auto archive = Archive::Open(env.dir() / "data" / "archive.db");
    EXPECT_TRUE(archive.ok());
    if (!archive.ok()) return t;
    for (const auto& [name, role, assets] :
         std::vector<std::tuple<std::string, TokenRole, std::vector<std::string>>>{
             {"admin", TokenRole::kAdmin, {}}, {"reader", TokenRole::kReader, {}}, {"other", TokenRole::kAdmin, {"other"}}}) {
      auto made = CreateApiToken(**archive, name, role, assets, std::chrono::seconds(0));
      EXPECT_TRUE(made.ok()) << made.status().ToString();
      if (made.ok()) t[name] = made->secret;
    }
  }
  ServerOptions o;
  o.auth.required = true;
  env.Restart(o);
  return t;
}

// ---------------------------------------------------------------- the cases

using Case = std::function<Outcome(Env&)>;

std::map<std::string, Case> Cases() {
  std::map<std::string, Case> c;

  // --- session folders -------------------------------------------------------------
  c["trajectory-malformed-line"] = [](Env& e) {
    const fs::path s = e.Session();
    SetLine(s / "trajectory.tum", 4, "1700000000.3 1 2 three 0 0 0 1");
    return e.Commit(s);
  };
  c["trajectory-nan-pose"] = [](Env& e) {
    const fs::path s = e.Session();
    std::string l = Line(s / "trajectory.tum", 5);
    l = l.substr(0, l.find(' ')) + " nan 0 0 0 0 0 1";
    SetLine(s / "trajectory.tum", 5, l);
    return e.Commit(s);
  };
  c["trajectory-non-monotonic"] = [](Env& e) {
    const fs::path s = e.Session();
    const std::string a = Line(s / "trajectory.tum", 4), b = Line(s / "trajectory.tum", 5);
    SetLine(s / "trajectory.tum", 4, b);
    SetLine(s / "trajectory.tum", 5, a);
    return e.Commit(s);
  };
  c["trajectory-duplicate-stamp"] = [](Env& e) {
    const fs::path s = e.Session();
    SetLine(s / "trajectory.tum", 5, Line(s / "trajectory.tum", 4));
    return e.Commit(s);
  };
  c["trajectory-zero-quaternion"] = [](Env& e) {
    const fs::path s = e.Session();
    std::string l = Line(s / "trajectory.tum", 4);
    l = l.substr(0, l.find(' ')) + " 1 2 3 0 0 0 0";
    SetLine(s / "trajectory.tum", 4, l);
    return e.Commit(s);
  };
  c["trajectory-empty"] = [](Env& e) {
    const fs::path s = e.Session();
    Spit(s / "trajectory.tum", "# timestamp tx ty tz qx qy qz qw\n");
    return e.Commit(s);
  };
  c["trajectory-missing"] = [](Env& e) {
    const fs::path s = e.Session();
    fs::remove(s / "trajectory.tum");
    return e.Commit(s);
  };
  c["calibration-missing"] = [](Env& e) {
    const fs::path s = e.Session();
    fs::remove(s / "calibration.yaml");
    return e.Commit(s);
  };
  c["calibration-garbage"] = [](Env& e) {
    const fs::path s = e.Session();
    Spit(s / "calibration.yaml", "%YAML:1.0\ncamera_matrix: [1, 2\n");
    return e.Commit(s);
  };
  c["calibration-size-mismatch"] = [](Env& e) {
    const fs::path s = e.Session();
    std::string y = Slurp(s / "calibration.yaml");
    y = std::regex_replace(y, std::regex("image_width: [0-9]+"), "image_width: 161");
    Spit(s / "calibration.yaml", y);
    return e.Commit(s);
  };
  c["metadata-garbage"] = [](Env& e) {
    const fs::path s = e.Session();
    Spit(s / "metadata.yaml", "asset: [unclosed\n");
    return e.Commit(s);
  };
  c["image-truncated-jpg"] = [](Env& e) {
    const fs::path s = e.Session();
    const fs::path jpg = Files(s / "images")[3];
    const std::string bytes = Slurp(jpg);
    Spit(jpg, bytes.substr(0, bytes.size() / 2));
    return e.Commit(s);
  };
  c["image-truncated-png"] = [](Env& e) {
    const fs::path s = e.Session();
    const fs::path png = FirstImageAsPng(s);
    const std::string bytes = Slurp(png);
    Spit(png, bytes.substr(0, bytes.size() * 10 / 120));  // ~10 of 120 rows
    return e.Commit(s);
  };
  c["image-huge-png"] = [](Env& e) {
    const fs::path s = e.Session();
    const fs::path png = FirstImageAsPng(s);
    std::string bytes = Slurp(png);
    const char k30000[8] = {0, 0, 0x75, 0x30, 0, 0, 0x75, 0x30};
    bytes.replace(16, 8, k30000, 8);
    Spit(png, bytes);
    std::string y = Slurp(s / "calibration.yaml");
    y = std::regex_replace(y, std::regex("image_width: [0-9]+"), "image_width: 30000");
    y = std::regex_replace(y, std::regex("image_height: [0-9]+"), "image_height: 30000");
    Spit(s / "calibration.yaml", y);
    return e.Commit(s);
  };
  c["image-not-an-image"] = [](Env& e) {
    const fs::path s = e.Session();
    Spit(Files(s / "images")[2], std::string(5000, 'x'));
    return e.Commit(s);
  };
  c["image-name-not-a-stamp"] = [](Env& e) {
    const fs::path s = e.Session();
    fs::copy(Files(s / "images")[0], s / "images" / "frame_01.jpg");
    return e.Commit(s);
  };
  c["image-outside-trajectory"] = [](Env& e) {
    const fs::path s = e.Session();
    fs::copy(Files(s / "images")[0], s / "images" / "1800000000000000000.jpg");
    return e.Commit(s);
  };
  c["scan-wrong-size"] = [](Env& e) {
    const fs::path s = e.Session();
    const fs::path bin = Files(s / "scans")[1];
    const std::string bytes = Slurp(bin);
    Spit(bin, bytes.substr(0, bytes.size() - 5));
    return e.Commit(s);
  };
  c["scan-empty"] = [](Env& e) {
    const fs::path s = e.Session();
    Spit(Files(s / "scans")[1], "");
    return e.Commit(s);
  };
  c["scan-nan-points"] = [](Env& e) {
    const fs::path s = e.Session();
    const fs::path bin = Files(s / "scans")[1];
    std::string bytes = Slurp(bin);
    const float nan = std::nanf("");
    for (size_t off = 0; off + 16 <= bytes.size(); off += 16) std::memcpy(bytes.data() + off, &nan, 4);
    Spit(bin, bytes);
    return e.Commit(s);
  };
  c["scan-pcd-bad-header"] = [](Env& e) {
    const fs::path s = e.Session();
    const fs::path bin = Files(s / "scans")[1];
    fs::remove(bin);
    Spit(fs::path(bin).replace_extension(".pcd"), "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4\nDATA ascii\n1 2 3\n");
    return e.Commit(s);
  };
  c["scans-none"] = [](Env& e) {
    const fs::path s = e.Session();
    fs::remove_all(s / "scans");
    return e.Commit(s);
  };

  // --- the upload tar ----------------------------------------------------------------
  const auto tar_case = [](std::function<void(TarWriter&)> add) {
    return [add](Env& e) { return Of(e.Upload(e.SessionTarWith(e.Session(), add)).status); };
  };
  c["tar-path-traversal"] = tar_case([](TarWriter& w) { (void)w.AddFile("scans/../../evil", "x"); });
  c["tar-absolute-path"] = tar_case([](TarWriter& w) { (void)w.AddFile("/etc/passwd", "x"); });
  c["tar-symlink"] = tar_case([](TarWriter& w) { (void)w.AddRaw("scans/1.bin", '2', "/etc/passwd", ""); });
  c["tar-hard-link"] = tar_case([](TarWriter& w) { (void)w.AddRaw("scans/2.bin", '1', "trajectory.tum", ""); });
  c["tar-device"] = tar_case([](TarWriter& w) { (void)w.AddRaw("scans/dev", '3', "", ""); });
  c["tar-outside-layout"] = tar_case([](TarWriter& w) { (void)w.AddFile("notes.txt", "x"); });
  c["tar-nested-directory"] = tar_case([](TarWriter& w) { (void)w.AddFile("scans/sub/1.bin", "x"); });
  c["tar-duplicate-entry"] = tar_case([](TarWriter& w) { (void)w.AddFile("./trajectory.tum", "x"); });
  c["tar-bad-checksum"] = [](Env& e) {
    std::string tar = e.Tar(e.Session());
    tar[10] ^= 1;
    return Of(e.Upload(tar).status);
  };
  c["tar-truncated"] = [](Env& e) {
    const std::string tar = e.Tar(e.Session());
    return Of(e.Upload(tar.substr(0, tar.size() / 2 + 100)).status);
  };
  c["tar-not-a-tar"] = [](Env& e) { return Of(e.Upload(std::string(4096, 'g')).status); };
  c["tar-v7-header"] = [](Env& e) {
    std::string tar = Env::TarWith([](TarWriter& w) { (void)w.AddFile("trajectory.tum", "1 0 0 0 0 0 0 1\n"); });
    std::memset(tar.data() + 257, 0, 8);  // no "ustar" magic and version
    unsigned sum = 0;
    for (size_t i = 0; i < 512; ++i) sum += (i >= 148 && i < 156) ? ' ' : static_cast<unsigned char>(tar[i]);
    std::snprintf(tar.data() + 148, 8, "%06o", sum);
    tar[155] = ' ';
    return Of(e.Upload(tar).status);
  };
  c["tar-sparse-file"] = [](Env& e) {
    const fs::path src = e.dir() / "sparse";
    fs::create_directories(src / "scans");
    {
      std::ofstream f(src / "scans" / "1700000000000000000.bin", std::ios::binary);
      f.seekp(1 << 20);
      f.write("x", 1);
    }
    const fs::path tar = e.dir() / "sparse.tar";
    const std::string cmd = "tar --format=gnu --sparse -C " + src.string() + " -cf " + tar.string() + " scans";
    if (std::system(cmd.c_str()) != 0) return Outcome{"no tar(1)", cmd};
    return Of(e.Upload(Slurp(tar)).status);
  };
  c["tar-file-over-limit"] = [](Env& e) {
    ServerOptions o = NoAuth();
    o.tar.max_file_bytes = 1000;
    e.Restart(o);
    return e.Commit(e.Session());
  };
  c["tar-too-many-entries"] = [](Env& e) {
    ServerOptions o = NoAuth();
    o.tar.max_entries = 10;
    e.Restart(o);
    return e.Commit(e.Session());
  };

  // --- uploads -------------------------------------------------------------------------
  const auto begin = [](const std::string& asset, const std::string& name, std::int64_t bytes, const std::string& sha) {
    return [=](Env& e) {
      v1::BeginUploadRequest r;
      r.set_asset(asset);
      r.set_session_name(name);
      r.set_total_bytes(bytes);
      r.set_sha256(sha);
      v1::Upload u;
      return Of(e.stub().BeginUpload(Ctx().get(), r, &u));
    };
  };
  const std::string sha(64, 'a');
  c["begin-unknown-asset"] = begin("tunnel", "visit", 1000, sha);
  c["begin-bad-session-name"] = begin(kAsset, "../visit", 1000, sha);
  c["begin-bad-sha256"] = begin(kAsset, "visit", 1000, "abc");
  c["begin-zero-bytes"] = begin(kAsset, "visit", 0, sha);
  c["begin-over-max-upload"] = begin(kAsset, "visit", 9ll << 40, sha);
  c["begin-duplicate-name"] = [begin, sha](Env& e) {
    (void)begin(kAsset, "visit", 1000, sha)(e);
    return begin(kAsset, "visit", 1000, std::string(64, 'b'))(e);
  };
  c["begin-over-staging-quota"] = [begin, sha](Env& e) {
    ServerOptions o = NoAuth();
    o.max_staging_bytes_per_asset = 1500;
    e.Restart(o);
    (void)begin(kAsset, "one", 1000, sha)(e);
    return begin(kAsset, "two", 1000, std::string(64, 'b'))(e);
  };
  c["begin-no-free-space"] = [begin, sha](Env& e) {
    ServerOptions o = NoAuth();
    o.min_free_bytes = std::numeric_limits<std::int64_t>::max() / 4;
    e.Restart(o);
    return begin(kAsset, "visit", 1000, sha)(e);
  };
  /// An upload begun for `tar`, its id.
  const auto begun = [](Env& e, const std::string& tar) {
    grpc::Status s;
    const v1::Upload u = Begin(e.stub(), kAsset, "visit", tar, &s);
    EXPECT_TRUE(s.ok()) << s.error_message();
    return u.upload_id();
  };
  c["chunk-bad-crc32"] = [begun](Env& e) {
    const std::string tar = e.Tar(e.Session());
    return Of(Chunk(e.stub(), begun(e, tar), 0, tar.substr(0, 1000), nullptr, Crc32("other")));
  };
  c["chunk-no-crc32"] = [begun](Env& e) {
    const std::string tar = e.Tar(e.Session());
    v1::UploadChunkRequest r;
    r.set_upload_id(begun(e, tar));
    r.set_data(tar.substr(0, 1000));
    v1::UploadChunkResponse resp;
    return Of(e.stub().UploadChunk(Ctx().get(), r, &resp));
  };
  c["chunk-oversize"] = [begun](Env& e) {
    const std::string tar = e.Tar(e.Session());
    return Of(Chunk(e.stub(), begun(e, tar), 0, tar.substr(0, (4 << 20) + 1)));
  };
  c["chunk-offset-gap"] = [begun](Env& e) {
    const std::string tar = e.Tar(e.Session());
    return Of(Chunk(e.stub(), begun(e, tar), 5000, tar.substr(5000, 1000)));
  };
  c["chunk-past-the-end"] = [begun](Env& e) {
    const std::string tar = e.Tar(e.Session()).substr(0, 1000);  // declared: 1000 bytes
    return Of(Chunk(e.stub(), begun(e, tar), 0, tar + "extra"));
  };
  c["commit-incomplete"] = [begun](Env& e) {
    const std::string tar = e.Tar(e.Session());
    const std::int64_t id = begun(e, tar);
    EXPECT_TRUE(Chunk(e.stub(), id, 0, tar.substr(0, 1000)).ok());
    v1::CommitUploadRequest r;
    r.set_upload_id(id);
    v1::Session s;
    return Of(e.stub().CommitUpload(Ctx().get(), r, &s));
  };
  c["commit-wrong-sha256"] = [](Env& e) {
    return Of(UploadChunked(e.stub(), kAsset, "visit", e.Tar(e.Session()), std::string(64, 'c')).status);
  };
  c["commit-disk-full"] = [](Env& e) {
    ServerOptions o = NoAuth();
    o.archive.testing_max_page_count = 200;  // 800 KB: the asset fits, a session does not
    e.Restart(o);
    const std::string tar = e.Tar(e.Session());
    Uploaded u = e.Upload(tar);
    v1::GetUploadRequest g;
    g.set_upload_id(u.upload_id);
    v1::Upload up;
    EXPECT_TRUE(e.stub().GetUpload(Ctx().get(), g, &up).ok());
    EXPECT_EQ(up.state(), v1::UPLOAD_STATE_RECEIVING) << "resumable: nothing to resend";
    EXPECT_EQ(up.received_bytes(), static_cast<std::int64_t>(tar.size()));
    return Of(u.status);
  };

  // --- ids and parameters ------------------------------------------------------------------
  c["session-unknown-id"] = [](Env& e) {
    v1::GetSessionRequest r;
    r.set_session_id(987654);
    v1::Session s;
    return Of(e.stub().GetSession(Ctx().get(), r, &s));
  };
  c["job-unknown-id"] = [](Env& e) {
    v1::GetJobRequest r;
    r.set_job_id(987654);
    v1::Job j;
    return Of(e.stub().GetJob(Ctx().get(), r, &j));
  };
  c["align-unknown-session"] = [](Env& e) {
    grpc::Status s;
    Align(e.stub(), 987654, &s);
    return Of(s);
  };
  c["export-voxel-nan"] = [](Env& e) {
    v1::ExportMapRequest r;
    r.set_session_id(1);
    r.set_voxel_m(std::nan(""));
    auto ctx = Ctx();
    auto reader = e.stub().ExportMap(ctx.get(), r);
    v1::MapChunk chunk;
    while (reader->Read(&chunk)) {
    }
    return Of(reader->Finish());
  };
  c["export-frame-overflow"] = [](Env& e) {
    const Uploaded up = e.Upload(e.Tar(e.Session(0)), "visit-0");
    EXPECT_TRUE(up.status.ok()) << up.status.error_message();
    v1::ExportTrajectoryRequest r;
    r.set_session_id(up.session.session_id());
    r.set_frame("session:99999999999999999999");
    v1::ExportTrajectoryResponse resp;
    return Of(e.stub().ExportTrajectory(Ctx().get(), r, &resp));
  };
  c["asset-bad-name"] = [](Env& e) { return Of(CreateAsset(e.stub(), "Bridge 7!")); };
  c["asset-duplicate"] = [](Env& e) { return Of(CreateAsset(e.stub(), kAsset)); };
  c["observations-radius-nan"] = [](Env& e) {
    v1::FindObservationsRequest r;
    r.set_asset(kAsset);
    r.set_radius_m(std::nan(""));
    v1::FindObservationsResponse resp;
    return Of(e.stub().FindObservations(Ctx().get(), r, &resp));
  };
  c["delete-root-with-others"] = [](Env& e) {
    const Uploaded root = e.Upload(e.Tar(e.Session(0)), "visit-0");
    EXPECT_TRUE(root.status.ok()) << root.status.error_message();
    EXPECT_TRUE(e.Upload(e.Tar(e.Session(1)), "visit-1").status.ok());
    v1::DeleteSessionRequest r;
    r.set_session_id(root.session.session_id());
    v1::DeleteSessionResponse out;
    return Of(e.stub().DeleteSession(Ctx().get(), r, &out));
  };
  c["session-id-after-delete"] = [](Env& e) {
    const Uploaded first = e.Upload(e.Tar(e.Session(0)), "visit-0");
    EXPECT_TRUE(first.status.ok()) << first.status.error_message();
    v1::DeleteSessionRequest r;
    r.set_session_id(first.session.session_id());
    r.set_force(true);  // the asset's root
    v1::DeleteSessionResponse out;
    EXPECT_TRUE(e.stub().DeleteSession(Ctx().get(), r, &out).ok());
    const Uploaded again = e.Upload(e.Tar(e.Session(0)), "visit-0");
    if (!again.status.ok()) return Of(again.status);
    return Outcome{"OK", "session " + std::to_string(again.session.session_id()) + " (the deleted one was " +
                             std::to_string(first.session.session_id()) + ")"};
  };
  c["display-name-escapes"] = [](Env& e) {
    v1::CreateAssetRequest r;
    r.set_name("tunnel");
    r.set_display_name("Tunnel \x1b]0;owned\x07\x1b[2J");
    v1::Asset a;
    const grpc::Status s = e.stub().CreateAsset(Ctx().get(), r, &a);
    return Outcome{GrpcCodeName(s.error_code()), "vlma prints " + cli::Printable(a.display_name())};
  };

  // --- who is asking -------------------------------------------------------------------------
  const auto as = [](const std::string& who) {
    return [who](Env& e) {
      std::map<std::string, std::string> t = StartWithTokens(e);
      const std::string secret = who == "wrong" ? NewTokenSecret() : t[who];
      v1::CreateAssetRequest r;
      r.set_name("tunnel");
      v1::Asset a;
      if (who == "other") {  // an admin of "other" asks about session 1 of "bridge"
        v1::GetSessionRequest g;
        g.set_session_id(1);
        v1::Session s;
        return Of(e.stub().GetSession(Ctx(60, secret).get(), g, &s));
      }
      return Of(e.stub().CreateAsset(Ctx(60, secret).get(), r, &a));
    };
  };
  c["auth-no-token"] = as("none");
  c["auth-wrong-token"] = as("wrong");
  c["auth-reader-creates-asset"] = as("reader");
  c["auth-other-asset-scope"] = [](Env& e) {
    std::map<std::string, std::string> t = StartWithTokens(e);
    v1::ListSessionsRequest r;
    r.set_asset(kAsset);
    v1::ListSessionsResponse out;
    return Of(e.stub().ListSessions(Ctx(60, t["other"]).get(), r, &out));
  };
  c["auth-rest-no-token"] = [](Env& e) {
    StartWithTokens(e);
    return Post(e, "/v1/assets", R"({"name":"tunnel"})");
  };

  // --- HTTP framing and origins --------------------------------------------------------------------
  c["http-text-plain"] = [](Env& e) { return Post(e, "/v1/assets", R"({"name":"tunnel"})", "", "text/plain"); };
  c["http-two-content-lengths"] = [](Env& e) { return Post(e, "/v1/assets", R"({"name":"tunnel"})", "Content-Length: 17\r\n"); };
  c["http-length-and-chunked"] = [](Env& e) {
    return Post(e, "/v1/assets", R"({"name":"tunnel"})", "Transfer-Encoding: chunked\r\n");
  };
  c["http-chunked-over-limit"] = [](Env& e) {
    TransportOptions t = Server::Loopback();
    t.max_request_body_bytes = 64 * 1024;
    e.Restart(NoAuth(), t);
    std::string req = "POST /v1/assets HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
                      "Transfer-Encoding: chunked\r\nConnection: close\r\n\r\n";
    for (int i = 0; i < 8; ++i) req += "4000\r\n" + std::string(0x4000, ' ') + "\r\n";
    req += "0\r\n\r\n";
    return OfHttp(RawHttp(e.server().http_port(), req));
  };
  c["http-foreign-origin"] = [](Env& e) {
    return Post(e, "/v1/assets", R"({"name":"tunnel"})", "Origin: https://evil.example\r\n");
  };
  c["http-foreign-host"] = [](Env& e) {
    TransportOptions t = Server::Loopback();
    t.public_hosts = {"vlma.agency.example"};
    e.Restart(NoAuth(), t);
    return OfHttp(RawHttp(e.server().http_port(), "GET /v1/assets HTTP/1.1\r\nHost: evil.example\r\nConnection: close\r\n\r\n"));
  };
  c["http-bad-json"] = [](Env& e) { return Post(e, "/v1/assets", R"({"name": )"); };
  c["http-slow-headers"] = [](Env& e) {
    std::vector<int> fds;
    for (int i = 0; i < 64; ++i) {  // more connections than a fixed pool of 4 threads
      const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
      sockaddr_in a{};
      a.sin_family = AF_INET;
      a.sin_port = htons(static_cast<std::uint16_t>(e.server().http_port()));
      a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
      if (::connect(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) == 0) (void)::send(fd, "GET /v1/as", 10, MSG_NOSIGNAL);
      fds.push_back(fd);
    }
    const auto start = Clock::now();
    Outcome o = OfHttp(RawHttp(e.server().http_port(), "GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n"));
    const double s = std::chrono::duration<double>(Clock::now() - start).count();
    for (const int fd : fds) ::close(fd);
    o.message += s < 1.0 ? " (within 1 s)" : " (took " + std::to_string(s) + " s)";
    return o;
  };
  return c;
}

// ---------------------------------------------------------------- the tests

TEST(BadInputTable, TheDocumentAndTheCasesAgree) {
  const std::vector<Row>& rows = DocRows();
  ASSERT_GE(rows.size(), 40u) << "docs/bad_inputs.md has too few rows (or was not found under " VLMA_SOURCE_DIR ")";
  const std::map<std::string, Case> cases = Cases();
  std::set<std::string> ids;
  for (const Row& r : rows) {
    EXPECT_TRUE(ids.insert(r.id).second) << "row " << r.id << " appears twice";
    EXPECT_TRUE(cases.count(r.id)) << "row " << r.id << " of docs/bad_inputs.md has no test case";
    EXPECT_FALSE(r.code.empty() || r.message.empty()) << r.id;
  }
  for (const auto& [id, unused] : cases) EXPECT_TRUE(ids.count(id)) << "case " << id << " has no row in docs/bad_inputs.md";
}

class BadInput : public ::testing::TestWithParam<Row> {};

TEST_P(BadInput, AnswersAsTheTableSays) {
  const Row& row = GetParam();
  const std::map<std::string, Case> cases = Cases();
  const auto it = cases.find(row.id);
  ASSERT_NE(it, cases.end()) << row.id;
  ASSERT_FALSE(SmallSessions().empty());
  Env env;
  const Outcome got = it->second(env);
  std::string shown = got.message.substr(0, 400);
  for (size_t i = 0; (i = shown.find('\n', i)) != std::string::npos;) shown.replace(i, 1, "\\n");
  std::printf("  %s -> %s: %s\n", row.id.c_str(), got.code.c_str(), shown.c_str());
  EXPECT_EQ(got.code, row.code) << row.input << "\n  message: " << got.message;
  EXPECT_NE(got.message.find(row.message), std::string::npos)
      << row.input << "\n  expected the message to contain: " << row.message << "\n  got: " << got.message;
  EXPECT_EQ(got.message.find(env.dir().string()), std::string::npos) << "no server paths in replies";
  // Nothing of a refused upload is stored or left in staging.
  if (row.code != "OK" && env.dir() / "data" / "staging" != fs::path() && fs::exists(env.dir() / "data" / "staging")) {
    EXPECT_EQ(StagingEntries(env.dir() / "data"), 0u) << row.id;
  }
}

std::string RowName(const ::testing::TestParamInfo<Row>& info) {
  std::string name = info.param.id;
  for (char& ch : name) {
    if (!std::isalnum(static_cast<unsigned char>(ch))) ch = '_';
  }
  return name;
}

INSTANTIATE_TEST_SUITE_P(Doc, BadInput, ::testing::ValuesIn(DocRows()), RowName);

}  // namespace
}  // namespace vlma::server
