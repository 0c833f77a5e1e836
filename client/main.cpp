// vlma: command-line client on CLI11. Offline commands work on session folders; remote
// commands talk to a vlma-server (client/remote.h).
#include <malloc.h>

#include <CLI/CLI.hpp>
#include <cstdio>
#include <functional>
#include <iostream>
#include <string>
#include <vector>

#include "client/bag_commands.h"
#include "client/changes.h"
#include "client/changes_remote.h"
#include "client/offline.h"
#include "client/remote.h"

namespace {

using namespace vlma::cli;
using vlma::Status;

constexpr int kExitUsage = 2;

constexpr const char* kFooter = R"(
From a bag: `vlma inspect BAG` suggests the `vlma import bag BAG --out DIR ...` command line;
`vlma upload BAG --asset NAME` converts it on the fly. Offline commands need no server. Remote commands talk to a
vlma-server over gRPC; their options --server, --json and --timeout go before or after
the command's name, as do --token-file F (default $VLMA_TOKEN), --tls-ca FILE (default
$VLMA_TLS_CA; TLS on), --tls-cert/--tls-key (mutual TLS) and --tls-server-name:
  upload SESSION_DIR|BAG --asset NAME [--name SESSION_NAME] [import flags]   (resumable)
  align SESSION_ID [--method M] [--reference ID,...] [--no-wait]
  assets | create-asset NAME | sessions --asset NAME | jobs [--session ID]
  history --asset NAME [--at X,Y,Z [--radius R] [--max-sessions N]]
  changes SESSION_ID [--against ID]                  (changes stored after alignments)
  timeline --asset NAME --at X,Y,Z [--radius R]      (surface distance per session, trend mm/year)
  export trajectory SESSION_ID [--frame asset|session|session:ID] --out FILE|-  (TUM)
  export map SESSION_ID [--frame asset|session|session:ID] --out FILE.ply [--voxel V]
  audit [--asset NAME] [--limit N]                                      (admin token)
  token create --name N --role reader|uploader|admin [--assets A,B] [--expires 90d] | token list | token revoke N
--server defaults to $VLMA_SERVER, else 127.0.0.1:50051.

`vlma align SESSION_ID` is the remote command, `vlma align --reference REF ...` the offline one.
Run `vlma <command> --help` for a command's options.

Exit codes: 0 ok; 2 bad input or usage, including requests the server rejects as
invalid (INVALID_ARGUMENT, NOT_FOUND, ALREADY_EXISTS, FAILED_PRECONDITION, OUT_OF_RANGE);
3 no_overlap (align); 4 server unreachable or server-side error.
)";

/// Everything one command line can fill.
struct CommandLine {
  RemoteOptions remote;
  OfflineAlignArgs offline_align;
  AlignArgs align;
  EvaluateArgs evaluate;
  PlotArgs plot;
  InspectArgs inspect;
  ImportBagArgs import_bag;
  UploadArgs upload;
  CreateAssetArgs create_asset;
  SessionsArgs sessions;
  JobsArgs jobs;
  HistoryArgs history;
  ExportArgs export_args;
  ChangesOfflineArgs changes_offline;
  ChangesRemoteArgs changes_remote;
  TimelineArgs timeline;
  AuditArgs audit;
  TokenArgs token;
};

int Usage(const std::string& command, const std::string& message) {
  std::cerr << "vlma" << (command.empty() ? "" : " " + command) << ": " << message << "\n"
            << "Run `vlma" << (command.empty() ? "" : " " + command) << " --help` for the options.\n";
  return kExitUsage;
}

/// A remote command: its arguments are checked, then the shared options, then it runs.
template <class A>
std::function<int()> Remote(CommandLine& cl, const char* name, A& args, Status (*check)(A&),
                            int (*run)(const RemoteOptions&, const A&)) {
  return [&cl, name, &args, check, run]() -> int {
    if (Status st = check(args); !st.ok()) return Usage(name, st.message());
    if (Status st = FinishRemoteOptions(cl.remote); !st.ok()) return Usage(name, st.message());
    return run(cl.remote, args);
  };
}

/// `align`: the remote form when SESSION_ID is given, else the offline one.
int Align(CommandLine& cl, const CLI::App& app, const CLI::App& sub) {
  const bool remote = !cl.align.session.empty();
  if (remote) {
    for (const CLI::Option* o : sub.get_options()) {
      if (o->count() > 0 && o->get_group().rfind("Offline", 0) == 0) {
        return Usage("align", o->get_name() + " is an option of the offline align (vlma align --reference REF "
                              "--target TGT --out OUT); with SESSION_ID the alignment runs on the server");
      }
    }
    if (Status st = CheckAlignArgs(cl.align); !st.ok()) return Usage("align", st.message());
    if (Status st = FinishRemoteOptions(cl.remote); !st.ok()) return Usage("align", st.message());
    return RunAlignRemote(cl.remote, cl.align);
  }
  if (RemoteOptionsGiven(app) || RemoteOptionsGiven(sub) || cl.align.no_wait) {
    return Usage("align", "--server, --json, --timeout, --token-file, --tls-* and --no-wait are for the remote align "
                         "(vlma align SESSION_ID)");
  }
  OfflineAlignArgs& o = cl.offline_align;
  o.reference = cl.align.reference_list;
  o.method = cl.align.method.empty() ? "vlma" : cl.align.method;
  o.no_scancontext = cl.align.no_scancontext;
  o.no_verify = cl.align.no_verify;
  o.no_lidar_retrieval = cl.align.no_lidar_retrieval;
  return AlignCommand(o);
}

CLI::App* AddAlign(CLI::App& app, CommandLine& cl) {
  CLI::App* sub = app.add_subcommand(
      "align", "align two session folders (offline: --reference REF --target TGT --out OUT), or queue the alignment "
               "of an uploaded session on the server (remote: SESSION_ID)");
  sub->add_option("SESSION_ID", cl.align.session, "remote: the uploaded session to align");
  sub->add_option("--reference", cl.align.reference_list,
                  "offline: the reference session folder; remote: align against these placed sessions only (ID,...)");
  sub->add_option("--method", cl.align.method, "vlma | vlma-rigid | vma | lma | gicp (default vlma)");
  sub->add_flag("--no-scancontext", cl.align.no_scancontext, "no ScanContext filter of the visual matches");
  sub->add_flag("--no-verify", cl.align.no_verify, "no essential-matrix verification");
  sub->add_flag("--no-lidar-retrieval", cl.align.no_lidar_retrieval, "no lidar (ScanContext) retrieval of matches");
  DefineOfflineAlignArgs(*sub, cl.offline_align);
  DefineAlignArgs(*sub, cl.align);
  AddRemoteOptions(*sub, cl.remote);
  return sub;
}

}  // namespace

int main(int argc, char** argv) {
  // Alignment allocates and frees multi-megabyte aggregates continually; keep freed memory
  // in the heap instead of unmapping it (page faults were ~10 % of the CPU time).
  mallopt(M_MMAP_THRESHOLD, 64 << 20);
  mallopt(M_TRIM_THRESHOLD, 256 << 20);

  CommandLine cl;
  CLI::App app("vlma: visual-lidar map alignment of repeated inspection sessions", "vlma");
  app.require_subcommand(1);
  AddRemoteOptions(app, cl.remote);

  std::vector<std::pair<CLI::App*, std::function<int()>>> commands;
  CLI::App* align = AddAlign(app, cl);
  commands.emplace_back(align, [&] { return Align(cl, app, *align); });

  CLI::App* evaluate = app.add_subcommand("evaluate", "ATE and map metrics of an alignment against ground truth");
  DefineEvaluateArgs(*evaluate, cl.evaluate);
  commands.emplace_back(evaluate, [&] { return EvaluateCommand(cl.evaluate); });
  CLI::App* plot = app.add_subcommand("plot", "top-down figure of trajectories given in one frame");
  DefinePlotArgs(*plot, cl.plot);
  commands.emplace_back(plot, [&] { return PlotCommand(cl.plot); });
  CLI::App* changes = app.add_subcommand(
      "changes", "changes between two aligned session folders (offline: --reference REF --target TGT --alignment OUT "
                 "--out DIR: changes.json, change_map.ply, changes.png, before/after images), or the changes a "
                 "server stored for a session (remote: SESSION [--against ID])");
  changes->add_option("SESSION", cl.changes_remote.session_text, "remote: the session whose stored changes to list");
  changes->add_option("--against", cl.changes_remote.against, "remote: only the changes against this reference session");
  AddChangesOfflineOptions(*changes, cl.changes_offline);
  AddRemoteOptions(*changes, cl.remote);
  commands.emplace_back(changes, [&]() -> int {
    if (cl.changes_remote.session_text.empty()) {
      if (RemoteOptionsGiven(*changes) || cl.changes_remote.against != 0) {
        return Usage("changes", "--against, --server, --json, --timeout, --token-file and --tls-* are for the remote "
                                "form (vlma changes SESSION)");
      }
      return RunChangesOffline(cl.changes_offline);
    }
    if (!cl.changes_offline.reference.empty() || !cl.changes_offline.target.empty() ||
        !cl.changes_offline.alignment.empty() || !cl.changes_offline.out.empty()) {
      return Usage("changes", "--reference/--target/--alignment/--out are the offline form; with SESSION the "
                              "changes come from the server");
    }
    if (Status st = CheckChangesRemoteArgs(cl.changes_remote); !st.ok()) return Usage("changes", st.message());
    if (Status st = FinishRemoteOptions(cl.remote); !st.ok()) return Usage("changes", st.message());
    return RunChangesRemote(cl.remote, cl.changes_remote);
  });

  CLI::App* inspect = app.add_subcommand("inspect", "topics, types, counts, rates, time span and tf frames of a bag, and "
                                                   "the vlma import command for it");
  DefineInspectArgs(*inspect, cl.inspect);
  commands.emplace_back(inspect, [&] { return InspectCommand(cl.inspect); });
  CLI::App* import = app.add_subcommand("import", "import recordings into a session folder");
  import->require_subcommand(1);
  CLI::App* import_bag = import->add_subcommand("bag", "ROS 1 / ROS 2 bags (.bag, .mcap, .db3) -> a session folder");
  DefineImportBagArgs(*import_bag, cl.import_bag);
  commands.emplace_back(import_bag, [&] { return ImportBagCommand(cl.import_bag); });

  auto remote = [&](const char* name, const char* what) {
    CLI::App* sub = app.add_subcommand(name, what);
    AddRemoteOptions(*sub, cl.remote);
    return sub;
  };
  CLI::App* upload = remote("upload", "tar, checksum and upload a session folder (resumable); prints the session id");
  DefineUploadArgs(*upload, cl.upload);
  commands.emplace_back(upload, Remote(cl, "upload", cl.upload, CheckUploadArgs, RunUpload));
  CLI::App* assets = remote("assets", "list the assets");
  commands.emplace_back(assets, [&] {
    if (Status st = FinishRemoteOptions(cl.remote); !st.ok()) return Usage("assets", st.message());
    return RunAssets(cl.remote);
  });
  CLI::App* create = remote("create-asset", "create an asset");
  DefineCreateAssetArgs(*create, cl.create_asset);
  commands.emplace_back(create, Remote(cl, "create-asset", cl.create_asset, CheckCreateAssetArgs, RunCreateAsset));
  CLI::App* sessions = remote("sessions", "list the sessions of an asset");
  DefineSessionsArgs(*sessions, cl.sessions);
  commands.emplace_back(sessions, Remote(cl, "sessions", cl.sessions, CheckSessionsArgs, RunSessions));
  CLI::App* jobs = remote("jobs", "list alignment jobs");
  DefineJobsArgs(*jobs, cl.jobs);
  commands.emplace_back(jobs, Remote(cl, "jobs", cl.jobs, CheckJobsArgs, RunJobs));
  CLI::App* timeline = remote("timeline", "how the surface at a point of an asset moved from session to session, "
                                          "with its trend (mm/year)");
  DefineTimelineArgs(*timeline, cl.timeline);
  commands.emplace_back(timeline, Remote(cl, "timeline", cl.timeline, CheckTimelineArgs, RunTimeline));
  CLI::App* history = remote("history", "an asset's sessions over time; with --at: the sessions that saw a point");
  DefineHistoryArgs(*history, cl.history);
  commands.emplace_back(history, Remote(cl, "history", cl.history, CheckHistoryArgs, RunHistory));
  CLI::App* exp = remote("export", "export trajectory|map SESSION_ID: a trajectory (TUM) or a map (PLY)");
  DefineExportArgs(*exp, cl.export_args);
  commands.emplace_back(exp, Remote(cl, "export", cl.export_args, CheckExportArgs, RunExport));
  CLI::App* audit = remote("audit", "the audit log of mutating calls, newest first (admin token)");
  DefineAuditArgs(*audit, cl.audit);
  commands.emplace_back(audit, Remote(cl, "audit", cl.audit, CheckAuditArgs, RunAudit));
  CLI::App* token = remote("token", "API tokens over the admin RPCs: create, list, revoke (admin token)");
  DefineTokenArgs(*token, cl.token);
  for (CLI::App* sub : token->get_subcommands([](CLI::App*) { return true; })) AddRemoteOptions(*sub, cl.remote);
  commands.emplace_back(token, Remote(cl, "token", cl.token, CheckTokenArgs, RunToken));

  app.footer(kFooter);  // after the subcommands, which would inherit it
  try {
    app.parse(argc, argv);
  } catch (const CLI::CallForHelp& e) {
    return app.exit(e);
  } catch (const CLI::ParseError& e) {
    const std::vector<CLI::App*> chosen = app.get_subcommands();
    if (argc < 2) {
      std::cerr << app.help();
      return kExitUsage;
    }
    if (chosen.empty()) {
      for (int i = 1; i < argc; ++i) {
        const std::string a = argv[i];
        if (a.empty() || a[0] == '-') continue;
        if (i > 1 && std::string(argv[i - 1]).rfind("--", 0) == 0 && std::string(argv[i - 1]) != "--json") continue;
        return Usage("", "unknown command '" + a + "'");
      }
    }
    return Usage(chosen.empty() ? "" : chosen.front()->get_name(), e.what());
  }
  for (auto& [sub, run] : commands) {
    if (!sub->parsed()) continue;
    const bool offline = sub == evaluate || sub == plot || (sub == changes && cl.changes_remote.session_text.empty()) ||
                         sub == inspect || sub == import_bag;
    if (offline && RemoteOptionsGiven(app)) {
      return Usage(sub->get_name(), "--server/--json/--timeout/--token-file/--tls-* before '" + sub->get_name() +
                                        "' are for remote commands; the offline command takes its own options "
                                        "after its name");
    }
    return run();
  }
  return Usage("", "no command given");
}
