#include "client/remote_args.h"

#include <algorithm>
#include <cctype>
#include <charconv>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <sstream>

namespace vlma::cli {
namespace {

bool Take(std::vector<std::string>& args, std::size_t i, std::string* value, Status* st) {
  if (i + 1 >= args.size()) {
    *st = InvalidArgument("missing value after " + args[i]);
    return false;
  }
  *value = args[i + 1];
  args.erase(args.begin() + static_cast<std::ptrdiff_t>(i), args.begin() + static_cast<std::ptrdiff_t>(i) + 2);
  return true;
}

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

Status NeedOption(const CommandLine& cl, const std::string& key, const std::string& meta) {
  if (!cl.has(key) || cl.get(key).empty()) return InvalidArgument("missing " + key + " " + meta);
  return Status::Ok();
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

}  // namespace

std::string DefaultServer() {
  const char* env = std::getenv("VLMA_SERVER");
  return env && *env ? env : "127.0.0.1:50051";
}

Status ExtractGlobalOptions(std::vector<std::string>& args, GlobalOptions& opts) {
  Status st;
  for (std::size_t i = 0; i < args.size();) {
    std::string value;
    if (args[i] == "--json") {
      opts.json = true;
      args.erase(args.begin() + static_cast<std::ptrdiff_t>(i));
    } else if (args[i] == "--server") {
      if (!Take(args, i, &value, &st)) return st;
      if (value.empty()) return InvalidArgument("--server needs an address (host:port)");
      opts.server = value;
      opts.server_given = true;
    } else if (args[i] == "--timeout") {
      if (!Take(args, i, &value, &st)) return st;
      VLMA_ASSIGN_OR_RETURN(opts.timeout_s, ParseNumber(value, "--timeout"));
      if (opts.timeout_s <= 0) return InvalidArgument("--timeout must be > 0 seconds, got " + value);
    } else {
      ++i;
    }
  }
  return Status::Ok();
}

CommandLine::CommandLine(const std::vector<std::string>& args, const std::set<std::string>& flags,
                         const std::set<std::string>& values) {
  for (std::size_t i = 0; i < args.size(); ++i) {
    const std::string& a = args[i];
    if (flags.count(a)) {
      flags_.insert(a);
    } else if (values.count(a)) {
      if (i + 1 >= args.size()) {
        status_ = InvalidArgument("missing value after " + a);
        return;
      }
      values_[a] = args[++i];
    } else if (a.size() > 1 && a[0] == '-') {
      status_ = InvalidArgument("unknown option '" + a + "'");
      return;
    } else {
      positional_.push_back(a);
    }
  }
}

std::string CommandLine::get(const std::string& key, const std::string& fallback) const {
  auto it = values_.find(key);
  return it == values_.end() ? fallback : it->second;
}

Status CommandLine::ExpectPositional(const std::vector<std::string>& names) const {
  if (positional_.size() < names.size()) return InvalidArgument("missing " + names[positional_.size()]);
  if (positional_.size() > names.size()) return InvalidArgument("unexpected argument '" + positional_[names.size()] + "'");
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

Result<UploadArgs> ParseUploadArgs(const std::vector<std::string>& args) {
  const CommandLine cl(args, {}, {"--asset", "--name"});
  VLMA_RETURN_IF_ERROR(cl.status());
  VLMA_RETURN_IF_ERROR(cl.ExpectPositional({"SESSION_DIR"}));
  VLMA_RETURN_IF_ERROR(NeedOption(cl, "--asset", "NAME"));
  VLMA_RETURN_IF_ERROR(ValidateAssetName(cl.get("--asset")));
  UploadArgs a{cl.positional()[0], cl.get("--asset"), cl.get("--name")};
  if (a.session_name.empty()) a.session_name = DirName(a.dir);
  if (a.session_name.empty()) return InvalidArgument("cannot derive a session name from '" + a.dir + "'; pass --name");
  return a;
}

Result<AlignArgs> ParseAlignArgs(const std::vector<std::string>& args) {
  const CommandLine cl(args, {"--no-wait", "--no-scancontext", "--no-verify", "--no-lidar-retrieval"},
                       {"--method", "--reference"});
  VLMA_RETURN_IF_ERROR(cl.status());
  VLMA_RETURN_IF_ERROR(cl.ExpectPositional({"SESSION_ID"}));
  AlignArgs a;
  VLMA_ASSIGN_OR_RETURN(a.session_id, ParseId(cl.positional()[0], "SESSION_ID"));
  a.method = cl.get("--method");
  static const std::set<std::string> kMethods = {"", "vlma", "vlma-rigid", "vma", "lma", "gicp"};
  if (!kMethods.count(a.method)) {
    return InvalidArgument("--method must be vlma, vlma-rigid, vma, lma or gicp, got '" + a.method + "'");
  }
  if (cl.has("--reference")) {
    VLMA_ASSIGN_OR_RETURN(a.references, ParseIdList(cl.get("--reference"), "--reference"));
  }
  a.no_wait = cl.has("--no-wait");
  a.no_scancontext = cl.has("--no-scancontext");
  a.no_verify = cl.has("--no-verify");
  a.no_lidar_retrieval = cl.has("--no-lidar-retrieval");
  return a;
}

Result<SessionsArgs> ParseSessionsArgs(const std::vector<std::string>& args) {
  const CommandLine cl(args, {}, {"--asset"});
  VLMA_RETURN_IF_ERROR(cl.status());
  VLMA_RETURN_IF_ERROR(cl.ExpectPositional({}));
  VLMA_RETURN_IF_ERROR(NeedOption(cl, "--asset", "NAME"));
  VLMA_RETURN_IF_ERROR(ValidateAssetName(cl.get("--asset")));
  return SessionsArgs{cl.get("--asset")};
}

Result<JobsArgs> ParseJobsArgs(const std::vector<std::string>& args) {
  const CommandLine cl(args, {}, {"--session"});
  VLMA_RETURN_IF_ERROR(cl.status());
  VLMA_RETURN_IF_ERROR(cl.ExpectPositional({}));
  JobsArgs a;
  if (cl.has("--session")) {
    VLMA_ASSIGN_OR_RETURN(a.session_id, ParseId(cl.get("--session"), "--session"));
  }
  return a;
}

Result<HistoryArgs> ParseHistoryArgs(const std::vector<std::string>& args) {
  const CommandLine cl(args, {}, {"--asset", "--at", "--radius", "--max-sessions"});
  VLMA_RETURN_IF_ERROR(cl.status());
  VLMA_RETURN_IF_ERROR(cl.ExpectPositional({}));
  VLMA_RETURN_IF_ERROR(NeedOption(cl, "--asset", "NAME"));
  VLMA_RETURN_IF_ERROR(ValidateAssetName(cl.get("--asset")));
  HistoryArgs a;
  a.asset = cl.get("--asset");
  if (cl.has("--at")) {
    VLMA_ASSIGN_OR_RETURN(a.at, ParsePoint(cl.get("--at")));
  }
  if ((cl.has("--radius") || cl.has("--max-sessions")) && !a.at) {
    return InvalidArgument("--radius and --max-sessions only apply with --at X,Y,Z");
  }
  if (cl.has("--radius")) {
    VLMA_ASSIGN_OR_RETURN(a.radius_m, ParseNumber(cl.get("--radius"), "--radius"));
    if (a.radius_m <= 0) return InvalidArgument("--radius must be > 0 metres, got " + cl.get("--radius"));
  }
  if (cl.has("--max-sessions")) {
    VLMA_ASSIGN_OR_RETURN(const std::int64_t n, ParseId(cl.get("--max-sessions"), "--max-sessions"));
    a.max_sessions = static_cast<int>(std::min<std::int64_t>(n, 1 << 30));
  }
  return a;
}

Result<ExportArgs> ParseExportArgs(const std::vector<std::string>& args) {
  const CommandLine cl(args, {}, {"--frame", "--out", "--voxel"});
  VLMA_RETURN_IF_ERROR(cl.status());
  if (cl.positional().empty() || (cl.positional()[0] != "trajectory" && cl.positional()[0] != "map")) {
    return InvalidArgument("export needs 'trajectory' or 'map' first");
  }
  VLMA_RETURN_IF_ERROR(cl.ExpectPositional({"trajectory|map", "SESSION_ID"}));
  ExportArgs a;
  a.what = cl.positional()[0];
  VLMA_ASSIGN_OR_RETURN(a.session_id, ParseId(cl.positional()[1], "SESSION_ID"));
  a.frame = cl.get("--frame", "asset");
  VLMA_RETURN_IF_ERROR(ValidateFrame(a.frame));
  VLMA_RETURN_IF_ERROR(NeedOption(cl, "--out", "FILE"));
  a.out = cl.get("--out");
  if (a.what == "map" && a.out == "-") return InvalidArgument("export map writes binary PLY: --out needs a file name");
  if (cl.has("--voxel")) {
    if (a.what != "map") return InvalidArgument("--voxel only applies to export map");
    VLMA_ASSIGN_OR_RETURN(a.voxel_m, ParseNumber(cl.get("--voxel"), "--voxel"));
    if (a.voxel_m <= 0) return InvalidArgument("--voxel must be > 0 metres, got " + cl.get("--voxel"));
  }
  return a;
}

Result<CreateAssetArgs> ParseCreateAssetArgs(const std::vector<std::string>& args) {
  const CommandLine cl(args, {}, {"--display-name", "--description"});
  VLMA_RETURN_IF_ERROR(cl.status());
  VLMA_RETURN_IF_ERROR(cl.ExpectPositional({"NAME"}));
  VLMA_RETURN_IF_ERROR(ValidateAssetName(cl.positional()[0]));
  return CreateAssetArgs{cl.positional()[0], cl.get("--display-name"), cl.get("--description")};
}

Status ParseNoArgs(const std::vector<std::string>& args) {
  const CommandLine cl(args, {}, {});
  VLMA_RETURN_IF_ERROR(cl.status());
  return cl.ExpectPositional({});
}

}  // namespace vlma::cli
