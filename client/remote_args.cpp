#include "client/remote_args.h"

#include "client/bag_commands.h"

#include <CLI/CLI.hpp>
#include <algorithm>
#include <cctype>
#include <charconv>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <set>
#include <sstream>

namespace vlma::cli {
namespace {

/// Group name of the shared remote options (RemoteOptionsGiven finds them by it).
constexpr const char* kRemoteGroup = "Remote options";

std::vector<std::string> Split(const std::string& text, char sep) {
  std::vector<std::string> parts;
  std::string part;
  std::istringstream in(text);
  while (std::getline(in, part, sep)) parts.push_back(part);
  if (!text.empty() && text.back() == sep) parts.emplace_back();
  return parts;
}

Result<std::vector<std::int64_t>> ParseIdList(const std::string& text, const std::string& what) {
  std::vector<std::int64_t> ids;
  for (const std::string& p : Split(text, ',')) {
    VLMA_ASSIGN_OR_RETURN(const std::int64_t id, ParseId(p, what));
    ids.push_back(id);
  }
  return ids;
}

std::string DirName(const std::string& dir) {
  std::filesystem::path p = std::filesystem::path(dir).lexically_normal();
  if (p.filename().empty()) p = p.parent_path();
  if (p.filename().empty() || p.filename() == "." || p.filename() == "..") {
    p = std::filesystem::absolute(p).lexically_normal();
    if (p.filename().empty()) p = p.parent_path();
  }
  return p.filename().string();
}

void AddAssetOption(CLI::App& app, std::string& asset) {
  app.add_option("--asset", asset, "asset name ([a-z0-9._-], 1-64 characters)")->required();
}

template <class A>
Result<A> ParseWith(const std::vector<std::string>& args, void (*define)(CLI::App&, A&), Status (*check)(A&)) {
  CLI::App app;
  A a;
  define(app, a);
  VLMA_RETURN_IF_ERROR(ParseCommandLine(app, args));
  VLMA_RETURN_IF_ERROR(check(a));
  return a;
}

}  // namespace

std::string DefaultServer() {
  const char* env = std::getenv("VLMA_SERVER");
  return env && *env ? env : "127.0.0.1:50051";
}

void AddRemoteOptions(CLI::App& app, RemoteOptions& opts) {
  app.add_option("--server", opts.server, "vlma-server gRPC address; default $VLMA_SERVER, else 127.0.0.1:50051")
      ->group(kRemoteGroup);
  app.add_flag("--json", opts.json, "print the response as protobuf JSON, one object, instead of text")
      ->group(kRemoteGroup);
  app.add_option("--timeout", opts.timeout_s, "deadline of single calls in seconds (default 30)")->group(kRemoteGroup);
  app.add_option("--token-file", opts.token_file, "file holding the API token (default: the token in $VLMA_TOKEN)")
      ->group(kRemoteGroup);
  app.add_option("--tls-ca", opts.tls_ca, "PEM CA certificates: connect over TLS, trusting them (default $VLMA_TLS_CA)")
      ->group(kRemoteGroup);
  app.add_option("--tls-cert", opts.tls_cert, "PEM client certificate, for a server that wants one (mutual TLS)")
      ->group(kRemoteGroup);
  app.add_option("--tls-key", opts.tls_key, "PEM private key of --tls-cert")->group(kRemoteGroup);
  app.add_option("--tls-server-name", opts.tls_server_name,
                 "name the server's certificate must carry (default: the --server host)")
      ->group(kRemoteGroup);
}

bool RemoteOptionsGiven(const CLI::App& app) {
  for (const CLI::Option* o : app.get_options()) {
    if (o->get_group() == kRemoteGroup && o->count() > 0) return true;
  }
  return false;
}

namespace {

/// The whole of a small file; `what` names its flag. INVALID_ARGUMENT when unreadable.
Result<std::string> ReadSmallFile(const std::string& path, const std::string& what) {
  std::error_code ec;
  if (!std::filesystem::is_regular_file(path, ec)) return InvalidArgument(what + ": no such file '" + path + "'");
  if (std::filesystem::file_size(path, ec) > (1u << 20)) return InvalidArgument(what + ": '" + path + "' is over 1 MiB");
  std::ifstream in(path, std::ios::binary);
  std::ostringstream text;
  text << in.rdbuf();
  if (!in) return InvalidArgument(what + ": cannot read '" + path + "'");
  return text.str();
}

std::string Trim(const std::string& s) {
  const auto space = [](unsigned char c) { return std::isspace(c) != 0; };
  auto b = std::find_if_not(s.begin(), s.end(), space);
  auto e = std::find_if_not(s.rbegin(), s.rend(), space).base();
  return b < e ? std::string(b, e) : std::string();
}

/// The token from --token-file, else $VLMA_TOKEN; checked to fit an HTTP/2 header.
Status ResolveToken(RemoteOptions& opts) {
  std::string from;
  if (!opts.token_file.empty()) {
    VLMA_ASSIGN_OR_RETURN(const std::string text, ReadSmallFile(opts.token_file, "--token-file"));
    opts.token = Trim(text);
    from = "--token-file " + opts.token_file;
    if (opts.token.empty()) return InvalidArgument(from + " is empty");
  } else if (const char* env = std::getenv("VLMA_TOKEN"); env && *env) {
    opts.token = Trim(env);
    from = "$VLMA_TOKEN";
  }
  const bool printable = std::all_of(opts.token.begin(), opts.token.end(), [](char c) { return c > 0x20 && c < 0x7F; });
  if (!printable || opts.token.size() > 4096) {
    opts.token.clear();
    return InvalidArgument(from + " does not hold a token (one line of printable characters without spaces)");
  }
  return Status::Ok();
}

Status ResolveTls(RemoteOptions& opts) {
  if (opts.tls_ca.empty()) {
    if (const char* env = std::getenv("VLMA_TLS_CA"); env && *env) opts.tls_ca = env;
  }
  if (opts.tls_cert.empty() != opts.tls_key.empty()) return InvalidArgument("--tls-cert and --tls-key go together");
  if (opts.tls_ca.empty()) {
    if (!opts.tls_cert.empty() || !opts.tls_server_name.empty()) {
      return InvalidArgument("--tls-cert, --tls-key and --tls-server-name need --tls-ca (or $VLMA_TLS_CA)");
    }
    return Status::Ok();
  }
  VLMA_ASSIGN_OR_RETURN(opts.tls_ca_pem, ReadSmallFile(opts.tls_ca, "--tls-ca"));
  if (opts.tls_ca_pem.find("-----BEGIN CERTIFICATE-----") == std::string::npos) {
    return InvalidArgument("--tls-ca: '" + opts.tls_ca + "' holds no PEM certificate");
  }
  if (!opts.tls_cert.empty()) {
    VLMA_ASSIGN_OR_RETURN(opts.tls_cert_pem, ReadSmallFile(opts.tls_cert, "--tls-cert"));
    VLMA_ASSIGN_OR_RETURN(opts.tls_key_pem, ReadSmallFile(opts.tls_key, "--tls-key"));
  }
  return Status::Ok();
}

}  // namespace

Status FinishRemoteOptions(RemoteOptions& opts) {
  if (!std::isfinite(opts.timeout_s) || opts.timeout_s <= 0) {
    return InvalidArgument("--timeout must be > 0 seconds, got " + std::to_string(opts.timeout_s));
  }
  if (opts.server.empty()) opts.server = DefaultServer();
  VLMA_RETURN_IF_ERROR(ResolveToken(opts));
  return ResolveTls(opts);
}

Status ParseCommandLine(CLI::App& app, std::vector<std::string> args) {
  std::reverse(args.begin(), args.end());  // CLI11 takes the vector last argument first
  try {
    app.parse(args);
  } catch (const CLI::CallForHelp&) {
    return InvalidArgument("--help");
  } catch (const CLI::ParseError& e) {
    return InvalidArgument(e.what());
  }
  return Status::Ok();
}

Result<double> ParseNumber(const std::string& text, const std::string& what) {
  double v = 0;
  const char* end = text.data() + text.size();
  auto [p, ec] = std::from_chars(text.data(), end, v);
  if (text.empty() || ec != std::errc() || p != end || !std::isfinite(v)) {
    return InvalidArgument(what + " expects a number, got '" + text + "'");
  }
  return v;
}

Result<Point3> ParsePoint(const std::string& text) {
  const std::vector<std::string> parts = Split(text, ',');
  if (parts.size() != 3) return InvalidArgument("--at expects X,Y,Z (three numbers, metres), got '" + text + "'");
  Point3 p;
  double* xyz[3] = {&p.x, &p.y, &p.z};
  for (int i = 0; i < 3; ++i) {
    auto v = ParseNumber(parts[static_cast<std::size_t>(i)], "--at");
    if (!v.ok()) return InvalidArgument("--at expects X,Y,Z (three numbers, metres), got '" + text + "'");
    *xyz[i] = *v;
  }
  return p;
}

Result<std::int64_t> ParseId(const std::string& text, const std::string& what) {
  std::int64_t v = 0;
  const char* end = text.data() + text.size();
  auto [p, ec] = std::from_chars(text.data(), end, v);
  if (text.empty() || ec != std::errc() || p != end || v <= 0) {
    return InvalidArgument(what + " must be a positive integer id, got '" + text + "'");
  }
  return v;
}

Status ValidateAssetName(const std::string& name) {
  auto ok_char = [](char c) { return (c >= 'a' && c <= 'z') || (c >= '0' && c <= '9') || c == '.' || c == '_' || c == '-'; };
  bool ok = !name.empty() && name.size() <= 64 && std::isalnum(static_cast<unsigned char>(name[0]));
  for (const char c : name) ok = ok && ok_char(c);
  if (!ok) {
    return InvalidArgument("bad asset name '" + name +
                           "': 1-64 characters of [a-z0-9._-], starting with a letter or digit");
  }
  return Status::Ok();
}

Status ValidateFrame(const std::string& frame) {
  if (frame.empty() || frame == "asset" || frame == "session") return Status::Ok();
  if (frame.rfind("session:", 0) == 0 && ParseId(frame.substr(8), "session").ok()) return Status::Ok();
  return InvalidArgument("--frame must be asset, session or session:ID, got '" + frame + "'");
}

// --- upload ------------------------------------------------------------------------------

constexpr const char* kUploadBagGroup = "Bag import (vlma upload BAG: converted on the fly)";

void DefineUploadArgs(CLI::App& app, UploadArgs& a) {
  app.add_option("SESSION_DIR", a.dir, "session folder, or a bag (.bag, .mcap, .db3, rosbag2 folder)")->required();
  AddAssetOption(app, a.asset);
  app.add_option("--name", a.session_name, "session name (default: the folder's or bag's name)");
  AddBagImportOptions(app, a.import, kUploadBagGroup);
  app.callback([&a, &app] { a.import_flags_given = BagImportOptionsGiven(app, kUploadBagGroup); });
}

Status CheckUploadArgs(UploadArgs& a) {
  VLMA_RETURN_IF_ERROR(ValidateAssetName(a.asset));
  a.bag = bag::LooksLikeBag(a.dir);
  if (a.import_flags_given && !a.bag) {
    return InvalidArgument("the bag import options are for bags; " + a.dir + " is not a .bag, .mcap, .db3 or rosbag2 folder");
  }
  if (a.bag) VLMA_RETURN_IF_ERROR(a.import.Validate());
  if (a.session_name.empty() && a.bag && !std::filesystem::is_directory(a.dir)) {
    a.session_name = std::filesystem::path(a.dir).stem().string();
  }
  if (a.session_name.empty()) a.session_name = DirName(a.dir);
  if (a.session_name.empty()) return InvalidArgument("cannot derive a session name from '" + a.dir + "'; pass --name");
  return Status::Ok();
}

// --- align -------------------------------------------------------------------------------

void DefineAlignArgs(CLI::App& app, AlignArgs& a) {
  app.add_flag("--no-wait", a.no_wait, "queue the job and print it instead of following it");
}

Status CheckAlignArgs(AlignArgs& a) {
  VLMA_ASSIGN_OR_RETURN(a.session_id, ParseId(a.session, "SESSION_ID"));
  static const std::set<std::string> kMethods = {"", "vlma", "vlma-rigid", "vma", "lma", "gicp"};
  if (!kMethods.count(a.method)) {
    return InvalidArgument("--method must be vlma, vlma-rigid, vma, lma or gicp, got '" + a.method + "'");
  }
  if (!a.reference_list.empty()) {
    VLMA_ASSIGN_OR_RETURN(a.references, ParseIdList(a.reference_list, "--reference"));
  }
  return Status::Ok();
}

namespace {
/// The remote align alone (tests): SESSION_ID and the options it shares with offline align.
void DefineRemoteAlignOnly(CLI::App& app, AlignArgs& a) {
  app.add_option("SESSION_ID", a.session)->required();
  app.add_option("--method", a.method);
  app.add_option("--reference", a.reference_list);
  app.add_flag("--no-scancontext", a.no_scancontext);
  app.add_flag("--no-verify", a.no_verify);
  app.add_flag("--no-lidar-retrieval", a.no_lidar_retrieval);
  DefineAlignArgs(app, a);
}
}  // namespace

// --- listings ------------------------------------------------------------------------------

void DefineSessionsArgs(CLI::App& app, SessionsArgs& a) { AddAssetOption(app, a.asset); }

Status CheckSessionsArgs(SessionsArgs& a) { return ValidateAssetName(a.asset); }

void DefineJobsArgs(CLI::App& app, JobsArgs& a) {
  app.add_option_function<std::string>(
      "--session",
      [&a](const std::string& v) {
        auto id = ParseId(v, "--session");
        if (!id.ok()) throw CLI::ValidationError(id.status().message());
        a.session_id = *id;
      },
      "only the jobs of this session");
}

Status CheckJobsArgs(JobsArgs&) { return Status::Ok(); }

void DefineHistoryArgs(CLI::App& app, HistoryArgs& a) {
  AddAssetOption(app, a.asset);
  app.add_option_function<std::string>(
      "--at", [&a](const std::string& v) { a.at_text = v, a.at_given = true; },
      "X,Y,Z in the asset frame, metres: the sessions whose cameras saw the point");
  app.add_option_function<double>(
      "--radius", [&a](const double& v) { a.radius_m = v, a.radius_given = true; }, "metres around --at (default 5)");
  app.add_option("--max-sessions", a.max_sessions, "at most this many sessions (with --at)");
}

Status CheckHistoryArgs(HistoryArgs& a) {
  VLMA_RETURN_IF_ERROR(ValidateAssetName(a.asset));
  if (a.at_given || a.radius_given || a.max_sessions != 0) {
    if (!a.at_given) return InvalidArgument("--radius and --max-sessions only apply with --at X,Y,Z");
    VLMA_ASSIGN_OR_RETURN(a.at, ParsePoint(a.at_text));
  }
  if (a.radius_m <= 0 || !std::isfinite(a.radius_m)) {
    return InvalidArgument("--radius must be > 0 metres, got " + std::to_string(a.radius_m));
  }
  if (a.max_sessions < 0) return InvalidArgument("--max-sessions must be > 0, got " + std::to_string(a.max_sessions));
  return Status::Ok();
}

void DefineExportArgs(CLI::App& app, ExportArgs& a) {
  app.add_option("WHAT", a.what, "trajectory (TUM) or map (binary PLY)")->required();
  app.add_option("SESSION_ID", a.session_id, "session id")->required();
  app.add_option("--frame", a.frame, "asset | session | session:ID (default asset)");
  app.add_option("--out", a.out, "output file; '-' prints a trajectory")->required();
  app.add_option_function<double>(
      "--voxel", [&a](const double& v) { a.voxel_m = v, a.voxel_given = true; }, "map voxel, metres");
  app.add_flag("--with-covariance", a.with_covariance,
               "trajectory, frame asset: also write each pose's 6x6 covariance (position m, rotation rad) and sigmas "
               "beside --out as STEM_covariance.csv");
}

std::string CovariancePath(const std::string& out) {
  const std::filesystem::path p(out);
  return (p.parent_path() / (p.stem().string() + "_covariance.csv")).string();
}

Status CheckExportArgs(ExportArgs& a) {
  if (a.what != "trajectory" && a.what != "map") return InvalidArgument("export needs 'trajectory' or 'map' first");
  if (a.session_id <= 0) return InvalidArgument("SESSION_ID must be a positive integer id");
  VLMA_RETURN_IF_ERROR(ValidateFrame(a.frame));
  if (a.frame.empty()) a.frame = "asset";
  if (a.what == "map" && a.out == "-") return InvalidArgument("export map writes binary PLY: --out needs a file name");
  if (a.voxel_given) {
    if (a.what != "map") return InvalidArgument("--voxel only applies to export map");
    if (!(a.voxel_m > 0)) return InvalidArgument("--voxel must be > 0 metres, got " + std::to_string(a.voxel_m));
  }
  if (a.with_covariance) {
    if (a.what != "trajectory") return InvalidArgument("--with-covariance only applies to export trajectory");
    if (a.frame != "asset") return InvalidArgument("--with-covariance needs --frame asset (the covariance's frame)");
    if (a.out == "-") return InvalidArgument("--with-covariance writes a file beside --out: --out needs a file name");
  }
  return Status::Ok();
}

void DefineCreateAssetArgs(CLI::App& app, CreateAssetArgs& a) {
  app.add_option("NAME", a.name, "asset name ([a-z0-9._-], 1-64 characters)")->required();
  app.add_option("--display-name", a.display_name, "a human name");
  app.add_option("--description", a.description, "free text");
}

Status CheckCreateAssetArgs(CreateAssetArgs& a) { return ValidateAssetName(a.name); }

// --- access --------------------------------------------------------------------------------

void DefineAuditArgs(CLI::App& app, AuditArgs& a) {
  app.add_option("--asset", a.asset, "only the events about this asset");
  app.add_option("--limit", a.limit, "the newest N events (default 50)");
}

Status CheckAuditArgs(AuditArgs& a) {
  if (!a.asset.empty()) VLMA_RETURN_IF_ERROR(ValidateAssetName(a.asset));
  if (a.limit <= 0) return InvalidArgument("--limit must be > 0, got " + std::to_string(a.limit));
  return Status::Ok();
}

void DefineTokenArgs(CLI::App& token, TokenArgs& a) {
  token.require_subcommand(1);
  CLI::App* create = token.add_subcommand("create", "make a token; its secret is the last line of stdout (shown once)");
  create->add_option("--name", a.name, "its name (unique among active tokens; letters, digits, . _ -)")->required();
  create->add_option("--role", a.role, "reader, uploader or admin")->required();
  create->add_option("--assets", a.assets, "asset names it may see (default: every asset)")->delimiter(',');
  create->add_option("--expires", a.expires, "lifetime: 90d, 12h, 30m, 45s or never (default never)");
  create->callback([&a] { a.action = "create"; });
  token.add_subcommand("list", "every token: name, role, state, times, assets (no secrets)")->callback([&a] {
    a.action = "list";
  });
  CLI::App* revoke = token.add_subcommand("revoke", "revoke the active token of that name");
  revoke->add_option("NAME", a.name, "the token's name")->required();
  revoke->callback([&a] { a.action = "revoke"; });
}

Result<std::int64_t> ParseLifetime(const std::string& text) {
  if (text == "never") return std::int64_t{0};
  std::int64_t n = 0;
  const char* end = text.data() + text.size();
  auto [p, ec] = std::from_chars(text.data(), end, n);
  static const std::map<std::string, std::int64_t> kUnits = {{"d", 86400}, {"h", 3600}, {"m", 60}, {"s", 1}};
  const auto unit = kUnits.find(std::string(p, end));
  if (text.empty() || ec != std::errc() || n <= 0 || unit == kUnits.end() || n > (std::int64_t{1} << 40)) {
    return InvalidArgument("--expires must be like 90d, 12h, 30m, 45s or never, got '" + text + "'");
  }
  return n * unit->second;
}

Status CheckTokenArgs(TokenArgs& a) {
  if (a.action == "create") {
    if (a.role != "reader" && a.role != "uploader" && a.role != "admin") {
      return InvalidArgument("--role must be reader, uploader or admin, got '" + a.role + "'");
    }
    for (const std::string& asset : a.assets) VLMA_RETURN_IF_ERROR(ValidateAssetName(asset));
    VLMA_ASSIGN_OR_RETURN(a.ttl_seconds, ParseLifetime(a.expires));
  }
  return Status::Ok();
}

// --- test entry points ------------------------------------------------------------------

Result<UploadArgs> ParseUploadArgs(const std::vector<std::string>& args) {
  return ParseWith(args, DefineUploadArgs, CheckUploadArgs);
}
Result<AlignArgs> ParseAlignArgs(const std::vector<std::string>& args) {
  return ParseWith(args, DefineRemoteAlignOnly, CheckAlignArgs);
}
Result<SessionsArgs> ParseSessionsArgs(const std::vector<std::string>& args) {
  return ParseWith(args, DefineSessionsArgs, CheckSessionsArgs);
}
Result<JobsArgs> ParseJobsArgs(const std::vector<std::string>& args) {
  return ParseWith(args, DefineJobsArgs, CheckJobsArgs);
}
Result<HistoryArgs> ParseHistoryArgs(const std::vector<std::string>& args) {
  return ParseWith(args, DefineHistoryArgs, CheckHistoryArgs);
}
Result<ExportArgs> ParseExportArgs(const std::vector<std::string>& args) {
  return ParseWith(args, DefineExportArgs, CheckExportArgs);
}
Result<CreateAssetArgs> ParseCreateAssetArgs(const std::vector<std::string>& args) {
  return ParseWith(args, DefineCreateAssetArgs, CheckCreateAssetArgs);
}
Result<AuditArgs> ParseAuditArgs(const std::vector<std::string>& args) {
  return ParseWith(args, DefineAuditArgs, CheckAuditArgs);
}
Result<TokenArgs> ParseTokenArgs(const std::vector<std::string>& args) {
  return ParseWith(args, DefineTokenArgs, CheckTokenArgs);
}
Result<RemoteOptions> ParseRemoteOptions(const std::vector<std::string>& args) {
  return ParseWith(args, AddRemoteOptions, FinishRemoteOptions);
}

}  // namespace vlma::cli
