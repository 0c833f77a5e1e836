#pragma once
/// The `vlma` remote commands: talk to a vlma-server over gRPC (proto/vlma/v1/vlma.proto).
/// upload, align, assets, create-asset, sessions, jobs, history, export. Human output by
/// default, protobuf JSON with --json. Exit codes: 0 ok, 2 bad input or usage (also a
/// request the server rejected as invalid), 3 no_overlap (align), 4 server unreachable or
/// server-side error.

#include <string>
#include <vector>

#include "client/remote_args.h"

namespace vlma::cli {

/// The remote part of `vlma --help`.
const char* RemoteUsage();

bool IsRemoteCommand(const std::string& name);

/// Runs remote command `name` with the arguments after it; returns the exit code.
/// Global options may also appear among `args`.
int RunRemote(const std::string& name, std::vector<std::string> args, GlobalOptions globals);

}  // namespace vlma::cli
