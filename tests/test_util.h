#pragma once
/// Helpers shared by the test binaries (header-only).

#include <unistd.h>

#include <filesystem>
#include <string>

#include <gtest/gtest.h>

#include "io/session.h"

namespace vlma::test {

/// An empty directory <tmp>/vlma_<binary>_<name>_<pid> (removed first if it exists), so
/// parallel test processes never share one.
inline std::filesystem::path FreshTempDir(const std::string& binary, const std::string& name) {
  const std::filesystem::path p = std::filesystem::temp_directory_path() /
                                  ("vlma_" + binary + "_" + name + "_" + std::to_string(::getpid()));
  std::filesystem::remove_all(p);
  std::filesystem::create_directories(p);
  return p;
}

/// LoadSession(dir), recording a test failure (and returning an empty session) on error.
inline Session LoadOrFail(const std::filesystem::path& dir) {
  auto s = LoadSession(dir);
  EXPECT_TRUE(s.ok()) << s.status().ToString();
  return s.ok() ? std::move(s).value() : Session{};
}

}  // namespace vlma::test
