#pragma once
/// The `vlma` remote commands: talk to a vlma-server over gRPC (proto/vlma/v1/vlma.proto).
/// upload, align, assets, create-asset, sessions, jobs, history, export, audit, token; each takes its
/// parsed, checked arguments (client/remote_args.h). Human output by default, protobuf JSON
/// with --json. Exit codes: 0 ok, 2 bad input (also a request the server rejected as
/// invalid), 3 no_overlap (align), 4 server unreachable or server-side error.

#include "client/remote_args.h"

namespace vlma::cli {

int RunUpload(const RemoteOptions& opts, const UploadArgs& a);
int RunAlignRemote(const RemoteOptions& opts, const AlignArgs& a);
int RunAssets(const RemoteOptions& opts);
int RunCreateAsset(const RemoteOptions& opts, const CreateAssetArgs& a);
int RunSessions(const RemoteOptions& opts, const SessionsArgs& a);
int RunJobs(const RemoteOptions& opts, const JobsArgs& a);
int RunHistory(const RemoteOptions& opts, const HistoryArgs& a);
int RunExport(const RemoteOptions& opts, const ExportArgs& a);
/// The audit log, newest first (admin tokens).
int RunAudit(const RemoteOptions& opts, const AuditArgs& a);
/// token create|list|revoke (admin tokens); create prints the secret as stdout's last line.
int RunToken(const RemoteOptions& opts, const TokenArgs& a);

}  // namespace vlma::cli
