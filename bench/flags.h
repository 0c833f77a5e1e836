#pragma once
/// "--flag value" parsing shared by the bench tools (header-only, no state).

#include <exception>
#include <functional>
#include <iostream>
#include <string>

namespace vlma::bench {

/// Calls set(flag, value) for each "--flag value" pair of argv[1..]. `set` returns false for
/// an unknown flag and may throw (std::stod, std::stoi) on a bad value. Returns false after
/// printing why on --help/-h, a flag without a value, an unknown flag or a bad value.
inline bool ParseFlagPairs(int argc, char** argv,
                           const std::function<bool(const std::string& flag, const std::string& value)>& set) {
  for (int i = 1; i < argc; ++i) {
    const std::string flag = argv[i];
    if (flag == "--help" || flag == "-h") return false;
    if (i + 1 >= argc) {
      std::cerr << "missing value for " << flag << "\n";
      return false;
    }
    const std::string value = argv[++i];
    try {
      if (!set(flag, value)) {
        std::cerr << "unknown flag " << flag << "\n";
        return false;
      }
    } catch (const std::exception&) {
      std::cerr << "bad value '" << value << "' for " << flag << "\n";
      return false;
    }
  }
  return true;
}

}  // namespace vlma::bench
