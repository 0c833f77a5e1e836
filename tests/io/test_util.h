#pragma once
/// Helpers shared by the io tests: temporary directories, file bytes, test data paths.

#include <unistd.h>

#include <atomic>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <optional>
#include <random>
#include <string>

#include <gtest/gtest.h>

namespace vlma::test {

inline std::filesystem::path DataDir() { return VLMA_IO_TEST_DATA; }

/// A fresh directory under the system temp dir, removed with its contents at scope exit.
class TempDir {
 public:
  TempDir() {
    static std::atomic<int> counter{0};
    const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
    const std::string name = std::string("vlma_io_") + (info ? info->name() : "test") + "_" +
                             std::to_string(::getpid()) + "_" + std::to_string(counter++);
    path_ = std::filesystem::temp_directory_path() / name;
    std::filesystem::remove_all(path_);
    std::filesystem::create_directories(path_);
  }
  ~TempDir() {
    std::error_code ec;
    std::filesystem::remove_all(path_, ec);
  }
  TempDir(const TempDir&) = delete;
  TempDir& operator=(const TempDir&) = delete;

  const std::filesystem::path& path() const { return path_; }
  std::filesystem::path operator/(const std::string& name) const { return path_ / name; }

 private:
  std::filesystem::path path_;
};

inline void WriteFile(const std::filesystem::path& path, const std::string& bytes) {
  if (path.has_parent_path()) std::filesystem::create_directories(path.parent_path());
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
}

inline std::string ReadFile(const std::filesystem::path& path) {
  std::ifstream in(path, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

/// `n` random bytes from a fixed seed.
inline std::string RandomBytes(size_t n, unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_int_distribution<int> byte(0, 255);
  std::string s(n, '\0');
  for (char& c : s) c = static_cast<char>(byte(rng));
  return s;
}

/// A copy of `bytes` with `count` bytes overwritten at random positions (fixed seed).
inline std::string Mutate(std::string bytes, int count, unsigned seed) {
  std::mt19937 rng(seed);
  if (bytes.empty()) return bytes;
  std::uniform_int_distribution<size_t> pos(0, bytes.size() - 1);
  std::uniform_int_distribution<int> byte(0, 255);
  for (int i = 0; i < count; ++i) bytes[pos(rng)] = static_cast<char>(byte(rng));
  return bytes;
}

/// Root of the real data (VLMA_REAL_DATA), or nullopt.
inline std::optional<std::filesystem::path> RealDataDir() {
  const char* dir = std::getenv("VLMA_REAL_DATA");
  if (dir == nullptr || *dir == '\0') return std::nullopt;
  return std::filesystem::path(dir);
}

}  // namespace vlma::test

/// Skips the current test unless VLMA_REAL_DATA is set; binds `var` to its path.
#define VLMA_REAL_DATA_OR_SKIP(var)                                                          \
  const auto var##_opt = ::vlma::test::RealDataDir();                                        \
  if (!var##_opt) GTEST_SKIP() << "VLMA_REAL_DATA unset: set it to the real data folder "   \
                                  "(e.g. ../shared/data/real) to run this test";             \
  const std::filesystem::path var = *var##_opt
