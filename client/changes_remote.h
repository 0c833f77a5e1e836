#pragma once
/// `vlma changes SESSION [--against ID]` and `vlma timeline --asset A --at X,Y,Z`: the
/// change reports and per-place timelines a vlma-server stored (README "Changes"). Human
/// tables by default, protobuf JSON with --json. Exit codes as the other remote commands.

#include <cstdint>
#include <optional>
#include <string>

#include "client/remote_args.h"

namespace vlma::cli {

struct ChangesRemoteArgs {
  std::string session_text;   ///< SESSION as typed (empty: the offline form)
  std::int64_t session_id = 0;
  std::int64_t against = 0;   ///< --against ID (0: every reference of the session)
};
struct TimelineArgs {
  std::string asset;
  std::string at_text;
  Point3 at;
  double radius_m = 0.2;
};

void DefineTimelineArgs(CLI::App& app, TimelineArgs& a);
Status CheckTimelineArgs(TimelineArgs& a);
Status CheckChangesRemoteArgs(ChangesRemoteArgs& a);

int RunChangesRemote(const RemoteOptions& opts, const ChangesRemoteArgs& a);
int RunTimeline(const RemoteOptions& opts, const TimelineArgs& a);

}  // namespace vlma::cli
