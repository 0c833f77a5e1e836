// The vlma-sim command line (CLI11): help, and parse errors that name the flag, exit 2.
#include <gtest/gtest.h>
#include <sys/wait.h>

#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <string>

namespace {

struct SimRun {
  int code = -1;
  std::string output;
};

SimRun VlmaSim(const std::string& args) {
  SimRun r;
  const char* dir = std::getenv("VLMA_BIN_DIR");
  const std::string exe = std::string(dir ? dir : "") + "/vlma-sim";
  if (!dir || !std::filesystem::exists(exe)) return r;
  FILE* p = ::popen(("'" + exe + "' " + args + " 2>&1").c_str(), "r");
  if (!p) return r;
  char buf[4096];
  for (std::size_t n; (n = std::fread(buf, 1, sizeof buf, p)) > 0;) r.output.append(buf, n);
  const int st = ::pclose(p);
  r.code = WIFEXITED(st) ? WEXITSTATUS(st) : -1;
  return r;
}

TEST(SimCli, HelpAndParseErrorsNameTheFlag) {
  if (VlmaSim("--help").code < 0) GTEST_SKIP() << "vlma-sim binary not found ($VLMA_BIN_DIR)";
  const SimRun help = VlmaSim("--help");
  EXPECT_EQ(help.code, 0);
  for (const char* flag : {"--scene", "--route", "--offset", "--changes", "--no-images", "--camera-rate"}) {
    EXPECT_NE(help.output.find(flag), std::string::npos) << flag;
  }
  const std::pair<const char*, const char*> cases[] = {
      {"--out /tmp/x", "--scene is required"},
      {"--scene tunnel --out /tmp/x", "--scene"},
      {"--scene lab --out /tmp/x --duration soon", "--duration"},
      {"--scene lab --out /tmp/x --offset 5-x", "--offset"},
      {"--scene lab --out /tmp/x --route sideways", "--route"},
      {"--scene lab --out /tmp/x --changes lots", "--changes"},
      {"--scene lab --out /tmp/x --bogus", "--bogus"},
      {"--scene lab --out /tmp/x --seed", "--seed"},
  };
  for (const auto& [args, needle] : cases) {
    const SimRun r = VlmaSim(args);
    EXPECT_EQ(r.code, 2) << args << "\n" << r.output;
    EXPECT_NE(r.output.find(needle), std::string::npos) << args << "\n" << r.output;
    EXPECT_NE(r.output.find("vlma-sim: "), std::string::npos) << r.output;
  }
}

}  // namespace
