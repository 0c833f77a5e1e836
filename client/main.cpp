// vlma: command-line client. Offline commands work on session folders; server commands
// talk to a vlma-server.
#include <cstdio>
#include <cstring>
#include <string>

#include "client/offline.h"

namespace {
constexpr const char* kUsage = R"(usage: vlma <command> [options]

Offline commands (session folders, no server needed):
  align     --reference REF --target TGT --out OUT [--method vlma|vlma-rigid|vma|lma|gicp]
            [--no-scancontext] [--no-verify] [--threads N] [--quiet]
  evaluate  --reference REF --target TGT --alignment OUT [--json]

Run `vlma <command> --help` for a command's options.
)";
}  // namespace

int main(int argc, char** argv) {
  if (argc < 2 || !std::strcmp(argv[1], "-h") || !std::strcmp(argv[1], "--help")) {
    std::fputs(kUsage, argc < 2 ? stderr : stdout);
    return argc < 2 ? 2 : 0;
  }
  const std::string cmd = argv[1];
  if (cmd == "align") return vlma::cli::AlignCommand(argc - 1, argv + 1);
  if (cmd == "evaluate") return vlma::cli::EvaluateCommand(argc - 1, argv + 1);
  std::fprintf(stderr, "vlma: unknown command '%s'\n%s", cmd.c_str(), kUsage);
  return 2;
}
