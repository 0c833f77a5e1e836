#pragma once
/// Simulated sessions shared by every test process of a build tree (header-only).
///
/// gtest_discover_tests runs each test in its own process, so a suite that simulated its
/// sessions in SetUpTestSuite re-simulated them once per test. CachedSimulation simulates
/// an option set once into <build>/test-data/<key>/ and every later call (any test binary,
/// any process) reuses it. The key holds every SimOptions field (except `out`) and the
/// identity of the simulator code linked into the test (a hash of the vlma_sim, vlma_io and
/// vlma_core libraries), so a changed simulator never serves stale sessions.
/// Concurrency: the first caller simulates under an exclusive flock (others wait for it
/// instead of simulating the same set on the same 2 cores), into a temporary directory
/// that is renamed into place only when complete: a reader never sees a partial set, and
/// a crashed writer leaves only a temp dir that the next writer removes.
/// The cached sessions are shared: tests must treat them as read-only (copy before
/// modifying).

#include <fcntl.h>
#include <sys/file.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <system_error>

#include "core/status.h"
#include "sim/simulator.h"

#ifndef VLMA_TEST_DATA_DIR
#error "VLMA_TEST_DATA_DIR must name the build tree's test-data folder (tests/CMakeLists.txt)"
#endif
#ifndef VLMA_SIM_LIBRARIES
#define VLMA_SIM_LIBRARIES ""
#endif

namespace vlma::test {

namespace sim_cache_detail {

namespace fs = std::filesystem;

inline std::uint64_t Fnv1a(std::uint64_t h, const char* data, size_t n) {
  for (size_t i = 0; i < n; ++i) {
    h ^= static_cast<unsigned char>(data[i]);
    h *= 1099511628211ull;
  }
  return h;
}

inline std::string Hex(std::uint64_t v) {
  char buf[17];
  std::snprintf(buf, sizeof buf, "%016llx", static_cast<unsigned long long>(v));
  return buf;
}

/// Every field of SimOptions but `out`, in a fixed order. When SimOptions gains a field,
/// the size check below fails to compile: add the field here.
inline std::string OptionsKey(const sim::SimOptions& o) {
  static_assert(sizeof(sim::SimOptions) == 272,
                "sim::SimOptions changed: add the new field to tests/sim_cache.h OptionsKey");
  std::ostringstream k;
  k.precision(17);
  k << sim::SceneKindName(o.scene) << "|seed=" << o.seed << "|n=" << o.sessions << "|d=" << o.duration
    << "|v=" << o.speed << "|routes=";
  for (sim::RouteMode r : o.routes) k << sim::RouteModeName(r) << ",";
  k << "|drift=" << o.drift_percent << "|offset=" << o.offset_min << "-" << o.offset_max
    << "|changes=" << sim::ChangeLevelName(o.changes) << "|texture=" << static_cast<int>(o.texture)
    << "|dropout=" << o.lidar_dropout << "|dark=" << o.darkness << "|foreign=" << o.foreign
    << "|chain=" << o.chain << "|cam=" << o.width << "x" << o.height << "f" << o.focal << "dist" << o.distortion
    << "|rates=" << o.camera_rate << "," << o.lidar_rate << "|fmt=" << o.image_format << "," << o.scan_format
    << "|images=" << o.write_images;
  return k.str();
}

/// Hash of the simulator libraries' contents (computed once per process); falls back to
/// this executable's size and mtime when a library file cannot be read.
inline const std::string& SimulatorIdentity() {
  static const std::string id = [] {
    std::uint64_t h = 1469598103934665603ull;
    const std::string list = VLMA_SIM_LIBRARIES;
    bool ok = !list.empty();
    std::stringstream items(list);
    std::string file;
    std::string buf(1 << 16, '\0');
    while (ok && std::getline(items, file, '|')) {
      std::ifstream in(file, std::ios::binary);
      if (!in) {
        ok = false;
        break;
      }
      while (in.read(buf.data(), static_cast<std::streamsize>(buf.size())) || in.gcount() > 0) {
        h = Fnv1a(h, buf.data(), static_cast<size_t>(in.gcount()));
      }
    }
    if (ok) return Hex(h);
    struct stat st {};
    if (::stat("/proc/self/exe", &st) != 0) return std::string("unknown");
    const std::string stamp = std::to_string(st.st_size) + "-" + std::to_string(st.st_mtim.tv_sec) + "-exe";
    return Hex(Fnv1a(h, stamp.data(), stamp.size()));
  }();
  return id;
}

/// Holds an exclusive flock on a file for its lifetime.
class FileLock {
 public:
  explicit FileLock(const fs::path& path) : fd_(::open(path.c_str(), O_CREAT | O_RDWR | O_CLOEXEC, 0644)) {
    if (fd_ >= 0) ::flock(fd_, LOCK_EX);
  }
  ~FileLock() {
    if (fd_ < 0) return;
    ::flock(fd_, LOCK_UN);
    ::close(fd_);
  }
  FileLock(const FileLock&) = delete;
  FileLock& operator=(const FileLock&) = delete;

 private:
  int fd_;
};

}  // namespace sim_cache_detail

/// The cache folder: $VLMA_TEST_DATA when set, else <build>/test-data.
inline std::filesystem::path TestDataDir() {
  const char* env = std::getenv("VLMA_TEST_DATA");
  return env && *env ? std::filesystem::path(env) : std::filesystem::path(VLMA_TEST_DATA_DIR);
}

/// The directory holding session_0 .. session_{K-1} and scenario.json simulated with
/// `options` (its `out` is ignored), simulating them first if no process has yet.
/// Errors: the simulator's status, or INTERNAL when the cache cannot be written.
inline Result<std::filesystem::path> CachedSimulation(sim::SimOptions options) {
  namespace fs = std::filesystem;
  using namespace sim_cache_detail;
  const std::string key = OptionsKey(options);
  const std::string options_hash = Hex(Fnv1a(1469598103934665603ull, key.data(), key.size()));
  const std::string prefix = std::string(sim::SceneKindName(options.scene)) + "-s" + std::to_string(options.seed) +
                             "-n" + std::to_string(options.sessions) + "-" + options_hash.substr(0, 12) + "-";
  const std::string name = prefix + SimulatorIdentity().substr(0, 12);
  const fs::path root = TestDataDir();
  const fs::path dir = root / name;
  if (fs::exists(dir / ".complete")) return dir;

  std::error_code ec;
  fs::create_directories(root, ec);
  if (ec) return Internal("cannot create the test data folder " + root.string() + ": " + ec.message());
  const FileLock lock(root / (prefix + "lock"));
  if (fs::exists(dir / ".complete")) return dir;  // simulated while we waited
  // Older simulator builds' copies of this option set, and temp dirs of crashed writers.
  for (const auto& e : fs::directory_iterator(root, ec)) {
    const std::string n = e.path().filename().string();
    if (e.is_directory() && n.rfind(prefix, 0) == 0 && n != name) fs::remove_all(e.path(), ec);
  }
  const fs::path tmp = root / (name + ".tmp" + std::to_string(::getpid()));
  fs::remove_all(tmp, ec);
  fs::remove_all(dir, ec);  // incomplete (no .complete): never published, but be safe
  fs::create_directories(tmp, ec);
  if (ec) return Internal("cannot create " + tmp.string() + ": " + ec.message());
  options.out = tmp;
  auto simulated = sim::Simulate(options);
  if (!simulated.ok()) {
    fs::remove_all(tmp, ec);
    return simulated.status();
  }
  std::ofstream(tmp / ".complete") << key << "\nsimulator " << SimulatorIdentity() << "\n";
  fs::rename(tmp, dir, ec);
  if (ec) {
    std::error_code ignored;
    fs::remove_all(tmp, ignored);
    if (fs::exists(dir / ".complete")) return dir;
    return Internal("cannot publish " + dir.string() + ": " + ec.message());
  }
  return dir;
}

}  // namespace vlma::test
