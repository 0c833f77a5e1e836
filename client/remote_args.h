#pragma once
/// Command lines of the `vlma` remote commands, parsed into plain structs without touching
/// the network (so usage errors exit 2 before any connection). Pure; thread-compatible.

#include <cstdint>
#include <map>
#include <optional>
#include <set>
#include <string>
#include <vector>

#include "core/status.h"

namespace vlma::cli {

/// Options valid before the command (and, for remote commands, anywhere after it).
struct GlobalOptions {
  std::string server;     ///< host:port or unix:/path
  bool json = false;      ///< protobuf JSON of the response on stdout
  double timeout_s = 30;  ///< deadline of unary calls
  bool server_given = false;  ///< --server was on the command line
};

/// Default server address: $VLMA_SERVER, else 127.0.0.1:50051.
std::string DefaultServer();

/// Removes --server ADDR, --json and --timeout S from `args` into `opts`.
/// Errors: a missing or bad value (INVALID_ARGUMENT).
Status ExtractGlobalOptions(std::vector<std::string>& args, GlobalOptions& opts);

/// Positional arguments plus "--flag" / "--key value" options from fixed lists.
class CommandLine {
 public:
  CommandLine(const std::vector<std::string>& args, const std::set<std::string>& flags,
              const std::set<std::string>& values);
  const Status& status() const { return status_; }
  bool has(const std::string& key) const { return values_.count(key) > 0 || flags_.count(key) > 0; }
  std::string get(const std::string& key, const std::string& fallback = "") const;
  const std::vector<std::string>& positional() const { return positional_; }
  /// The positional arguments must be exactly `names` (for the message).
  Status ExpectPositional(const std::vector<std::string>& names) const;

 private:
  std::map<std::string, std::string> values_;
  std::set<std::string> flags_;
  std::vector<std::string> positional_;
  Status status_;
};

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
  std::string dir, asset, session_name;  ///< session_name: the directory's name if not given
};
struct AlignArgs {
  std::int64_t session_id = 0;
  std::string method;
  bool no_wait = false;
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
  std::optional<Point3> at;
  double radius_m = 5.0;
  int max_sessions = 0;
};
struct ExportArgs {
  std::string what;  ///< "trajectory" or "map"
  std::int64_t session_id = 0;
  std::string frame = "asset";
  std::string out;
  double voxel_m = 0;  ///< map only; 0: server default
};
struct CreateAssetArgs {
  std::string name, display_name, description;
};

Result<UploadArgs> ParseUploadArgs(const std::vector<std::string>& args);
Result<AlignArgs> ParseAlignArgs(const std::vector<std::string>& args);
Result<SessionsArgs> ParseSessionsArgs(const std::vector<std::string>& args);
Result<JobsArgs> ParseJobsArgs(const std::vector<std::string>& args);
Result<HistoryArgs> ParseHistoryArgs(const std::vector<std::string>& args);
Result<ExportArgs> ParseExportArgs(const std::vector<std::string>& args);
Result<CreateAssetArgs> ParseCreateAssetArgs(const std::vector<std::string>& args);
/// `assets` takes no arguments.
Status ParseNoArgs(const std::vector<std::string>& args);

}  // namespace vlma::cli
