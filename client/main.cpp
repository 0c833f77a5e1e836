// vlma: command-line client. Offline commands work on session folders; remote commands
// talk to a vlma-server (client/remote.h).
#include <malloc.h>

#include <cstdio>
#include <cstring>
#include <string>
#include <vector>

#include "client/offline.h"
#include "client/remote.h"

namespace {
constexpr const char* kUsage = R"(usage: vlma [--server ADDR] [--json] [--timeout S] <command> [options]

Offline commands (session folders, no server needed):
  align     --reference REF --target TGT --out OUT [--method vlma|vlma-rigid|vma|lma|gicp]
            [--no-scancontext] [--no-verify] [--threads N] [--quiet]
  evaluate  --reference REF --target TGT --alignment OUT [--reference-trajectory FILE] [--json]
  plot      --out FIGURE.png [--map MAP.ply] [--title TEXT] [LABEL=]TRAJECTORY.tum ...

)";

constexpr const char* kMore = "\nRun `vlma <command> --help` for a command's options.\n";

void PrintUsage(std::FILE* to) {
  std::fputs(kUsage, to);
  std::fputs(vlma::cli::RemoteUsage(), to);
  std::fputs(kMore, to);
}

bool IsGlobalOption(const std::string& a) { return a == "--server" || a == "--json" || a == "--timeout"; }

/// `vlma align SESSION_ID ...` is remote; `vlma align --reference ...` is offline.
bool IsRemoteAlign(int argc, char** argv, int cmd_index) {
  return cmd_index + 1 < argc && argv[cmd_index + 1][0] != '-';
}

int Offline(const std::string& cmd, int argc, char** argv, int cmd_index, bool had_globals) {
  if (had_globals) {
    std::fprintf(stderr, "vlma: --server/--json/--timeout before '%s' are for remote commands; the offline "
                         "command takes its own options after its name\n", cmd.c_str());
    return 2;
  }
  if (cmd == "align") return vlma::cli::AlignCommand(argc - cmd_index, argv + cmd_index);
  if (cmd == "plot") return vlma::cli::PlotCommand(argc - cmd_index, argv + cmd_index);
  return vlma::cli::EvaluateCommand(argc - cmd_index, argv + cmd_index);
}
}  // namespace

int main(int argc, char** argv) {
  // Alignment allocates and frees multi-megabyte aggregates continually; keep freed memory
  // in the heap instead of unmapping it (page faults were ~10 % of the CPU time).
  mallopt(M_MMAP_THRESHOLD, 64 << 20);
  mallopt(M_TRIM_THRESHOLD, 256 << 20);
  // Global options before the command.
  std::vector<std::string> globals;
  int i = 1;
  while (i < argc && IsGlobalOption(argv[i])) {
    globals.emplace_back(argv[i]);
    if (std::strcmp(argv[i], "--json") != 0 && i + 1 < argc) globals.emplace_back(argv[++i]);
    ++i;
  }
  if (i >= argc || !std::strcmp(argv[i], "-h") || !std::strcmp(argv[i], "--help")) {
    PrintUsage(i >= argc ? stderr : stdout);
    return i >= argc ? 2 : 0;
  }
  const std::string cmd = argv[i];
  const bool offline = cmd == "evaluate" || cmd == "plot" || (cmd == "align" && !IsRemoteAlign(argc, argv, i));
  if (offline) return Offline(cmd, argc, argv, i, !globals.empty());
  if (!vlma::cli::IsRemoteCommand(cmd)) {
    std::fprintf(stderr, "vlma: unknown command '%s'\n\n", cmd.c_str());
    PrintUsage(stderr);
    return 2;
  }
  vlma::cli::GlobalOptions opts;
  if (vlma::Status st = vlma::cli::ExtractGlobalOptions(globals, opts); !st.ok()) {
    std::fprintf(stderr, "vlma: %s\n", st.message().c_str());
    return 2;
  }
  std::vector<std::string> args(argv + i + 1, argv + argc);
  return vlma::cli::RunRemote(cmd, std::move(args), opts);
}
