#pragma once
/// Command lines of the `vlma` remote commands on CLI11, parsed into plain structs without
/// touching the network (so usage errors exit 2 before any connection).
///
/// Each command has a Define*Args (adds its positionals and options to a CLI11 subcommand,
/// bound to the struct) and a Check*Args (what CLI11 cannot say: ids, names, frames, option
/// combinations; INVALID_ARGUMENT naming the flag). The options every remote command shares
/// live in RemoteOptions and are added by AddRemoteOptions, to the subcommand and to the
/// main app (so `vlma --server H assets` and `vlma assets --server H` both work): a new
/// shared option is one field and one line there.
/// Parse*Args run a whole command line (without the command name) through the same
/// definitions, for tests. Pure; thread-compatible.

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "core/status.h"
#include "io/bag/import.h"

namespace CLI {
class App;
}

namespace vlma::cli {

/// Options common to every remote command (before or after the command's name).
struct RemoteOptions {
  std::string server;     ///< host:port or unix:/path; empty until FinishRemoteOptions
  bool json = false;      ///< protobuf JSON of the response on stdout
  double timeout_s = 30;  ///< deadline of unary calls, seconds (> 0)
  std::string token_file;       ///< --token-file: a file holding the API token
  std::string tls_ca;           ///< --tls-ca / $VLMA_TLS_CA: PEM roots; set = TLS
  std::string tls_cert, tls_key;  ///< --tls-cert/--tls-key: client certificate (mutual TLS)
  std::string tls_server_name;  ///< --tls-server-name: the name the server's certificate must carry
  // Filled by FinishRemoteOptions:
  std::string token;  ///< the API token (from token_file, else $VLMA_TOKEN); empty: none
  std::string tls_ca_pem, tls_cert_pem, tls_key_pem;  ///< file contents
};

/// Adds --server ADDR, --json, --timeout S, --token-file F and the --tls-* options to `app`,
/// bound to `opts`.
void AddRemoteOptions(CLI::App& app, RemoteOptions& opts);
/// True when any option AddRemoteOptions added to `app` was given.
bool RemoteOptionsGiven(const CLI::App& app);
/// Validates after parsing and fills defaults: server = DefaultServer() when not given; the
/// token read from --token-file (else $VLMA_TOKEN; surrounding whitespace dropped; a token
/// must be printable ASCII without spaces), TLS files read (--tls-ca else $VLMA_TLS_CA).
/// INVALID_ARGUMENT naming the flag or variable (never the token) when one is unusable.
/// Reads files: not pure.
Status FinishRemoteOptions(RemoteOptions& opts);

/// Default server address: $VLMA_SERVER, else 127.0.0.1:50051.
std::string DefaultServer();

struct Point3 {
  double x = 0, y = 0, z = 0;
};

/// "X,Y,Z" (finite decimals, metres).
Result<Point3> ParsePoint(const std::string& text);
/// A positive decimal id; `what` names it in the message ("SESSION_ID").
Result<std::int64_t> ParseId(const std::string& text, const std::string& what);
/// A finite number; `what` names it.
Result<double> ParseNumber(const std::string& text, const std::string& what);
/// 1-64 characters of [a-z0-9._-], starting with a letter or digit.
Status ValidateAssetName(const std::string& name);
/// "asset", "session" or "session:<id>"; empty is "asset".
Status ValidateFrame(const std::string& frame);

struct UploadArgs {
  std::string dir, asset, session_name;  ///< session_name: the folder's (bag's) name if not given
  bool bag = false;                      ///< `dir` is a bag, converted on the fly
  bag::ImportOptions import;             ///< the bag import flags
  bool import_flags_given = false;
};
struct AlignArgs {
  std::string session;  ///< as typed; session_id once checked
  std::int64_t session_id = 0;
  std::string method;
  bool no_wait = false;
  std::string reference_list;  ///< "ID,ID" as typed
  std::vector<std::int64_t> references;
  bool no_scancontext = false, no_verify = false, no_lidar_retrieval = false;
};
struct SessionsArgs {
  std::string asset;
};
struct JobsArgs {
  std::int64_t session_id = 0;  ///< 0: all
};
struct HistoryArgs {
  std::string asset;
  std::string at_text;  ///< --at as typed
  bool at_given = false;
  std::optional<Point3> at;
  double radius_m = 5.0;
  bool radius_given = false;
  int max_sessions = 0;
};
struct ExportArgs {
  std::string what;  ///< "trajectory" or "map"
  std::int64_t session_id = 0;
  std::string frame = "asset";
  std::string out;
  double voxel_m = 0;  ///< map only; 0: server default
  bool voxel_given = false;
  /// trajectory only: also write each pose's covariance to CovariancePath(out).
  bool with_covariance = false;
};
/// Where `export trajectory --with-covariance --out OUT` writes the covariance CSV: beside
/// OUT, its stem + "_covariance.csv" (aligned.tum -> aligned_covariance.csv).
std::string CovariancePath(const std::string& out);
struct CreateAssetArgs {
  std::string name, display_name, description;
};
struct AuditArgs {
  std::string asset;  ///< only events about this asset; empty: all
  int limit = 50;     ///< newest events shown (> 0)
};
struct TokenArgs {
  std::string action;  ///< "create", "list" or "revoke"
  std::string name;
  std::string role;                 ///< create: reader | uploader | admin
  std::vector<std::string> assets;  ///< create: empty = every asset
  std::string expires = "never";    ///< create: 90d, 12h, 30m, 45s or never
  std::int64_t ttl_seconds = 0;     ///< from expires; 0 = never
};

void DefineUploadArgs(CLI::App& app, UploadArgs& a);
Status CheckUploadArgs(UploadArgs& a);
/// The remote align's own options (SESSION_ID is added by the caller, which shares the
/// `align` command with the offline form).
void DefineAlignArgs(CLI::App& app, AlignArgs& a);
Status CheckAlignArgs(AlignArgs& a);
void DefineSessionsArgs(CLI::App& app, SessionsArgs& a);
Status CheckSessionsArgs(SessionsArgs& a);
void DefineJobsArgs(CLI::App& app, JobsArgs& a);
Status CheckJobsArgs(JobsArgs& a);
void DefineHistoryArgs(CLI::App& app, HistoryArgs& a);
Status CheckHistoryArgs(HistoryArgs& a);
void DefineExportArgs(CLI::App& app, ExportArgs& a);
Status CheckExportArgs(ExportArgs& a);
void DefineCreateAssetArgs(CLI::App& app, CreateAssetArgs& a);
Status CheckCreateAssetArgs(CreateAssetArgs& a);
void DefineAuditArgs(CLI::App& app, AuditArgs& a);
Status CheckAuditArgs(AuditArgs& a);
/// `token` gets the subcommands create, list and revoke; `a.action` is set by the one parsed.
void DefineTokenArgs(CLI::App& token, TokenArgs& a);
Status CheckTokenArgs(TokenArgs& a);
/// "90d", "12h", "30m", "45s" -> seconds; "never" -> 0.
Result<std::int64_t> ParseLifetime(const std::string& text);

/// Runs `args` (no program or command name) through `app`; CLI11's parse errors become
/// INVALID_ARGUMENT with its message (which names the flag). --help is INVALID_ARGUMENT too.
Status ParseCommandLine(CLI::App& app, std::vector<std::string> args);

Result<UploadArgs> ParseUploadArgs(const std::vector<std::string>& args);
Result<AlignArgs> ParseAlignArgs(const std::vector<std::string>& args);
Result<SessionsArgs> ParseSessionsArgs(const std::vector<std::string>& args);
Result<JobsArgs> ParseJobsArgs(const std::vector<std::string>& args);
Result<HistoryArgs> ParseHistoryArgs(const std::vector<std::string>& args);
Result<ExportArgs> ParseExportArgs(const std::vector<std::string>& args);
Result<CreateAssetArgs> ParseCreateAssetArgs(const std::vector<std::string>& args);
Result<AuditArgs> ParseAuditArgs(const std::vector<std::string>& args);
/// args start with the action: {"create", "--name", "ci", "--role", "reader"}.
Result<TokenArgs> ParseTokenArgs(const std::vector<std::string>& args);
/// Any remote command's shared options among `args` (e.g. {"--json", "--timeout", "5"}).
Result<RemoteOptions> ParseRemoteOptions(const std::vector<std::string>& args);

}  // namespace vlma::cli
