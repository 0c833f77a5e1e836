// vlma-server: the session archive server (gRPC + REST/JSON) over DATA_DIR/archive.db, and
// its maintenance commands (tokens, check, backup, restore). Command line: CLI11.
#include <malloc.h>
#include <pthread.h>
#include <signal.h>

#include <CLI/CLI.hpp>
#include <algorithm>
#include <cstdio>
#include <ctime>
#include <string>
#include <thread>

#include "server/auth.h"
#include "server/service.h"
#include "server/transport.h"

namespace {

using vlma::Archive;
using vlma::Status;
using vlma::server::AlignmentServiceImpl;
using vlma::server::ServerOptions;
using vlma::server::Transport;
using vlma::server::TransportOptions;

constexpr int kExitOk = 0;       ///< clean shutdown after SIGINT / SIGTERM; a command that worked
constexpr int kExitFailure = 1;  ///< cannot open the data dir / archive, cannot bind, check found problems
constexpr int kExitUsage = 2;    ///< bad command line

constexpr const char* kDescription = R"(Serves vlma.v1.AlignmentService over gRPC and REST/JSON, archiving sessions in
DIR/archive.db (DIR is created if missing). Every call needs an API token
("authorization: Bearer <token>"; make one with `vlma-server token create`) unless
--insecure-no-auth, which is refused unless both listeners are loopback addresses.)";

constexpr const char* kFooter = R"(Without a subcommand it serves. `vlma-server COMMAND --help` shows a command's options.

Once both listeners are bound it prints one line to stdout:
  vlma-server listening grpc=HOST:PORT http=HOST:PORT
(the addresses as bound: 0.0.0.0 means every interface). SIGINT / SIGTERM: stop
accepting, let in-flight calls finish (5 s), stop the workers (a running alignment job
ends INTERRUPTED), exit.

Exit status: 0 clean shutdown (or a command that worked), 1 start-up or run-time
failure (check: problems found), 2 usage error.)";

int Fail(const std::string& message) {
  std::fprintf(stderr, "vlma-server: %s\n", message.c_str());
  return kExitFailure;
}

bool IsLoopback(const std::string& address) {
  if (address.empty() || address.rfind("unix:", 0) == 0) return true;
  std::string host;
  int port = 0;
  if (!vlma::server::ParseHostPort(address, &host, &port).ok()) return false;
  return host == "localhost" || host == "::1" || host.rfind("127.", 0) == 0;
}

std::string Time(vlma::TimeNs ns) {
  if (ns == 0) return "-";
  const std::time_t t = static_cast<std::time_t>(ns / 1'000'000'000);
  std::tm tm{};
  gmtime_r(&t, &tm);
  char buf[32];
  std::strftime(buf, sizeof buf, "%Y-%m-%d %H:%M:%SZ", &tm);
  return buf;
}

std::string Joined(const std::vector<std::string>& v, const char* empty) {
  std::string out;
  for (const std::string& s : v) out += (out.empty() ? "" : ",") + s;
  return out.empty() ? empty : out;
}

vlma::Result<std::unique_ptr<Archive>> OpenArchive(const std::string& data_dir, bool create) {
  std::error_code ec;
  if (create) std::filesystem::create_directories(data_dir, ec);
  if (ec) return vlma::Internal("cannot create the data directory " + data_dir + ": " + ec.message());
  vlma::ArchiveOptions o;
  o.create_if_missing = create;
  auto a = Archive::Open(std::filesystem::path(data_dir) / "archive.db", o);
  if (!a.ok() && a.status().code() == vlma::StatusCode::kNotFound) {
    return vlma::NotFound("no archive in '" + data_dir + "' (" + a.status().message() + ")");
  }
  return a;
}

// ---------------------------------------------------------------- serve

struct ServeArgs {
  ServerOptions options;
  TransportOptions transport;
  bool skip_startup_check = false;
};

int Serve(ServeArgs& a) {
  ServerOptions& options = a.options;
  TransportOptions& transport = a.transport;
  if (options.data_dir.empty()) {
    std::fprintf(stderr, "vlma-server: --data-dir is required (run vlma-server --help)\n");
    return kExitUsage;
  }
  if (!options.auth.required && !(IsLoopback(transport.grpc_address) && IsLoopback(transport.http_address))) {
    std::fprintf(stderr,
                 "vlma-server: --insecure-no-auth lets anyone who reaches the ports do anything; it is refused "
                 "unless --grpc and --http are loopback addresses (127.0.0.1, ::1)\n");
    return kExitUsage;
  }
  if (options.auth.required && transport.tls_cert_file.empty() &&
      !(IsLoopback(transport.grpc_address) && IsLoopback(transport.http_address))) {
    std::fprintf(stderr,
                 "vlma-server: warning: listening beyond loopback without TLS: API tokens travel in clear text "
                 "(use --tls-cert/--tls-key, or a TLS proxy)\n");
  }
  if (Status s = options.Validate(); !s.ok()) {
    std::fprintf(stderr, "vlma-server: %s\n", s.ToString().c_str());
    return kExitUsage;
  }
  // A chunk must fit in a gRPC message (plus its envelope) and, base64, in a REST body.
  transport.max_message_bytes = std::max<size_t>(transport.max_message_bytes, options.max_chunk_bytes + (1u << 20));
  transport.max_request_body_bytes =
      std::max<size_t>(transport.max_request_body_bytes, options.max_chunk_bytes * 2 + (1u << 20));
  if (Status s = transport.Validate(); !s.ok()) {
    std::fprintf(stderr, "vlma-server: %s\n", s.ToString().c_str());
    return kExitUsage;
  }

  // Signals are taken by one thread with sigwait; every other thread inherits the mask.
  sigset_t signals;
  sigemptyset(&signals);
  sigaddset(&signals, SIGINT);
  sigaddset(&signals, SIGTERM);
  pthread_sigmask(SIG_BLOCK, &signals, nullptr);

  auto service = AlignmentServiceImpl::Create(options);
  if (!service.ok()) return Fail(service.status().ToString());
  if (!a.skip_startup_check) {
    auto report = (*service)->archive().Check(vlma::CheckDepth::kQuick);
    if (!report.ok()) return Fail("start-up check: " + report.status().ToString());
    if (!report->ok()) {
      for (const std::string& p : report->problems) std::fprintf(stderr, "vlma-server: archive problem: %s\n", p.c_str());
      return Fail("the archive failed its start-up check (" + std::to_string(report->problem_count) +
                  " problem(s)); run `vlma-server check --data-dir " + options.data_dir.string() +
                  " --full`, restore a backup, or start with --skip-startup-check to serve it anyway");
    }
  }
  vlma::server::MetricsRegistry metrics;
  if (Status s = (*service)->RegisterMetrics(&metrics); !s.ok()) return Fail(s.ToString());
  vlma::server::Authorizer* auth = (*service)->authorizer();
  transport.interceptors = [auth] {
    std::vector<std::unique_ptr<grpc::experimental::ServerInterceptorFactoryInterface>> v;
    v.push_back(vlma::server::MakeAuditInterceptorFactory(auth));
    return v;
  };
  if (options.auth.required) {
    transport.authorize_http = [auth](const std::string& header) {
      return auth->CheckHeader(header, vlma::TokenRole::kReader);
    };
  }
  auto server = Transport::Start(transport, service->get(), &metrics);
  if (!server.ok()) return Fail(server.status().ToString());
  std::string line = "vlma-server listening grpc=" + (*server)->grpc_listen_address();
  if (!transport.http_address.empty()) line += " http=" + (*server)->http_listen_address();
  std::printf("%s\n", line.c_str());
  std::fflush(stdout);

  std::thread waiter([&signals, t = server->get()] {
    int sig = 0;
    sigwait(&signals, &sig);
    std::fprintf(stderr, "vlma-server: %s, shutting down\n", sig == SIGINT ? "SIGINT" : "SIGTERM");
    t->Shutdown();
  });
  (*server)->Wait();
  waiter.join();
  server->reset();   // the transport references the service
  service->reset();  // stops the workers
  return kExitOk;
}

// ---------------------------------------------------------------- maintenance commands

int TokenCreate(const std::string& data_dir, const std::string& name, const std::string& role_name,
                const std::vector<std::string>& assets, const std::string& expires) {
  auto role = vlma::ParseTokenRole(role_name);
  if (!role.ok()) return Fail("--role: " + role.status().message());
  auto lifetime = vlma::server::ParseTokenLifetime(expires);
  if (!lifetime.ok()) return Fail("--expires: " + lifetime.status().message());
  auto archive = OpenArchive(data_dir, true);
  if (!archive.ok()) return Fail(archive.status().ToString());
  auto t = vlma::server::CreateApiToken(**archive, name, *role, assets, *lifetime);
  if (!t.ok()) return Fail(t.status().ToString());
  std::fprintf(stderr, "token '%s': role %s, assets %s, expires %s. Its secret follows; it is shown only now.\n",
               t->record.name.c_str(), vlma::TokenRoleName(t->record.role), Joined(t->record.assets, "all").c_str(),
               Time(t->record.expires_at).c_str());
  std::printf("%s\n", t->secret.c_str());
  return kExitOk;
}

int TokenList(const std::string& data_dir) {
  auto archive = OpenArchive(data_dir, false);
  if (!archive.ok()) return Fail(archive.status().ToString());
  auto tokens = (*archive)->ListTokens();
  if (!tokens.ok()) return Fail(tokens.status().ToString());
  std::printf("%-24s %-9s %-8s %-21s %-21s %-21s %s\n", "NAME", "ROLE", "STATE", "CREATED", "EXPIRES", "LAST USED",
              "ASSETS");
  const vlma::TimeNs now = std::chrono::duration_cast<std::chrono::nanoseconds>(
                               std::chrono::system_clock::now().time_since_epoch())
                               .count();
  for (const vlma::TokenRecord& t : *tokens) {
    const char* state = t.revoked_at != 0 ? "revoked" : (t.expires_at != 0 && t.expires_at <= now ? "expired" : "active");
    std::printf("%-24s %-9s %-8s %-21s %-21s %-21s %s\n", t.name.c_str(), vlma::TokenRoleName(t.role), state,
                Time(t.created_at).c_str(), Time(t.expires_at).c_str(), Time(t.last_used_at).c_str(),
                Joined(t.assets, "all").c_str());
  }
  return kExitOk;
}

int TokenRevoke(const std::string& data_dir, const std::string& name) {
  auto archive = OpenArchive(data_dir, false);
  if (!archive.ok()) return Fail(archive.status().ToString());
  auto t = (*archive)->RevokeToken(name);
  if (!t.ok()) return Fail(t.status().ToString());
  std::printf("token '%s' revoked at %s\n", t->name.c_str(), Time(t->revoked_at).c_str());
  return kExitOk;
}

int Check(const std::string& data_dir, bool full) {
  auto archive = OpenArchive(data_dir, false);
  if (!archive.ok()) return Fail(archive.status().ToString());
  auto report = (*archive)->Check(full ? vlma::CheckDepth::kFull : vlma::CheckDepth::kQuick);
  if (!report.ok()) return Fail(report.status().ToString());
  std::printf("%s check of %s/archive.db: %zu sessions, %zu scans, %zu keyframes, %zu alignments", full ? "full" : "quick",
              data_dir.c_str(), report->sessions, report->scans, report->keyframes, report->alignments);
  if (full) std::printf(", %zu blobs decoded", report->blobs_checked);
  std::printf(" in %.1f s\n", report->seconds);
  for (const std::string& p : report->problems) std::printf("problem: %s\n", p.c_str());
  if (report->problem_count > report->problems.size()) {
    std::printf("... and %zu more problems\n", report->problem_count - report->problems.size());
  }
  std::printf("%s\n", report->ok() ? "ok" : (std::to_string(report->problem_count) + " problem(s)").c_str());
  return report->ok() ? kExitOk : kExitFailure;
}

int Backup(const std::string& data_dir, const std::string& out) {
  const auto start = std::chrono::steady_clock::now();
  if (Status s = Archive::Backup(std::filesystem::path(data_dir) / "archive.db", out); !s.ok()) {
    return Fail(s.ToString());
  }
  std::error_code ec;
  const auto bytes = std::filesystem::file_size(out, ec);
  std::printf("backup of %s/archive.db written to %s (%.1f MB, %.1f s)\n", data_dir.c_str(), out.c_str(),
              static_cast<double>(bytes) / 1e6,
              std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count());
  return kExitOk;
}

int Restore(const std::string& file, const std::string& data_dir) {
  if (Status s = Archive::Restore(file, std::filesystem::path(data_dir) / "archive.db"); !s.ok()) {
    return Fail(s.ToString());
  }
  std::printf("restored %s into %s/archive.db\n", file.c_str(), data_dir.c_str());
  return kExitOk;
}

/// Sizes with an optional K/M/G/T suffix (powers of 1024).
std::string SizeHelp(std::uint64_t bytes) { return std::to_string(bytes >> 20) + " MiB"; }

}  // namespace

int main(int argc, char** argv) {
  // Alignment jobs allocate and free multi-megabyte aggregates continually; keep freed
  // memory in the heap instead of unmapping it (page faults were ~10 % of the CPU time).
  mallopt(M_MMAP_THRESHOLD, 64 << 20);
  mallopt(M_TRIM_THRESHOLD, 256 << 20);

  CLI::App app{kDescription, "vlma-server"};
  app.require_subcommand(0, 1);
  app.footer(kFooter);
  const CLI::AsSizeValue sizes{false};  // 4K, 8M, 8G, ... (powers of 1024)

  ServeArgs serve;
  ServerOptions& o = serve.options;
  TransportOptions& t = serve.transport;
  std::string data_dir;
  app.add_option("--data-dir", data_dir, "archive, uploads and staging directory (required)");
  app.add_option("--grpc", t.grpc_address, "gRPC listener host:port (port 0 = any)")->capture_default_str();
  app.add_option("--http", t.http_address, "REST, /healthz, /metrics listener host:port (port 0 = any; \"\" = none)")
      ->capture_default_str();
  app.add_option("--workers", o.workers, "alignment worker threads")->check(CLI::Range(1, 64))->capture_default_str();
  app.add_option("--max-upload-bytes", o.max_upload_bytes, "largest upload (tar) accepted, bytes (suffixes K M G T)")
      ->transform(sizes)->check(CLI::PositiveNumber)->default_str(SizeHelp(o.max_upload_bytes));
  app.add_option("--max-chunk-bytes", o.max_chunk_bytes, "largest upload chunk, bytes")
      ->transform(sizes)->check(CLI::Range(std::uint64_t{1}, std::uint64_t{256} << 20))->default_str(SizeHelp(o.max_chunk_bytes));
  app.add_option("--max-staging-bytes", o.max_staging_bytes, "open uploads of every asset together, bytes")
      ->transform(sizes)->check(CLI::PositiveNumber)->default_str(SizeHelp(o.max_staging_bytes));
  app.add_option("--max-staging-bytes-per-asset", o.max_staging_bytes_per_asset, "open uploads of one asset, bytes")
      ->transform(sizes)->check(CLI::PositiveNumber)->default_str(SizeHelp(o.max_staging_bytes_per_asset));
  app.add_option("--min-free-bytes", o.min_free_bytes,
                 "free space BeginUpload keeps on the data volume beside 2 x the open uploads, bytes")
      ->transform(sizes)->default_str(SizeHelp(o.min_free_bytes));
  app.add_option("--tls-cert", t.tls_cert_file, "PEM certificate chain: gRPC over TLS and REST over HTTPS")
      ->check(CLI::ExistingFile);
  app.add_option("--tls-key", t.tls_key_file, "PEM private key of --tls-cert")->check(CLI::ExistingFile);
  app.add_option("--tls-client-ca", t.tls_client_ca_file, "PEM CA: require client certificates it signed (mutual TLS)")
      ->check(CLI::ExistingFile);
  app.add_option("--allowed-origin", t.allowed_origins,
                 "an origin (scheme://host[:port]) whose web pages may call the REST API (CORS); repeatable");
  app.add_option("--public-host", t.public_hosts,
                 "a host name clients use to reach the HTTP listener (Host check, beside loopback and the "
                 "listen address); repeatable");
  app.add_option("--http-max-connections", t.http.max_connections, "HTTP connections served at once")
      ->check(CLI::Range(8, 65536))->capture_default_str();
  app.add_option("--max-streams", o.max_streams, "long-lived WatchJob / ExportMap streams at once (more: 429)")
      ->check(CLI::Range(1, 100000))->capture_default_str();
  bool insecure = false;
  app.add_flag("--changes", o.detect_changes,
               "after each successful alignment, compute the session's changes against the latest earlier "
               "overlapping session (or AlignOptions.changes_reference_session_id) and store them");
  app.add_option("--changes-max-seconds", o.changes.max_seconds, "change detection of one session stops after this")
      ->check(CLI::PositiveNumber)->capture_default_str();
  app.add_option("--changes-threads", o.changes.engine.num_threads, "threads of one change detection")
      ->check(CLI::Range(1, 64))->capture_default_str();
  app.add_flag("--insecure-no-auth", insecure,
               "serve without tokens (every caller is an admin); refused unless both listeners are loopback");
  bool reflection = false;
  app.add_flag("--grpc-reflection", reflection,
               "serve gRPC reflection (the API schema, for grpcurl); it answers without a token");
  app.add_flag("--skip-startup-check", serve.skip_startup_check,
               "serve even when the start-up check of the archive finds problems");

  // token create | list | revoke
  CLI::App* token = app.add_subcommand("token", "API tokens (the same as the admin RPCs CreateToken, ListTokens, RevokeToken)");
  token->require_subcommand(1);
  std::string token_dir, token_name, token_role, expires = "never";
  std::vector<std::string> token_assets;
  CLI::App* create = token->add_subcommand("create", "make a token; its secret is the last line of stdout (shown once)");
  create->add_option("--data-dir", token_dir, "the server's data directory")->required();
  create->add_option("--role", token_role, "reader, uploader or admin")->required()
      ->check(CLI::IsMember({"reader", "uploader", "admin"}));
  create->add_option("--name", token_name, "its name (unique among active tokens; letters, digits, . _ -)")->required();
  create->add_option("--assets", token_assets, "asset names it may see (default: every asset)")->delimiter(',');
  create->add_option("--expires", expires, "lifetime: 90d, 12h, 30m, 45s or never")->capture_default_str();
  CLI::App* list = token->add_subcommand("list", "every token: name, role, state, times, assets (no secrets)");
  list->add_option("--data-dir", token_dir, "the server's data directory")->required();
  CLI::App* revoke = token->add_subcommand("revoke", "revoke the active token of that name");
  revoke->add_option("NAME", token_name, "the token's name")->required();
  revoke->add_option("--data-dir", token_dir, "the server's data directory")->required();

  std::string check_dir;
  bool full = false;
  CLI::App* check = app.add_subcommand(
      "check", "integrity of the archive: SQLite's check, foreign keys, references; --full: every blob's CRC too");
  check->add_option("--data-dir", check_dir, "the server's data directory")->required();
  check->add_flag("--full", full, "PRAGMA integrity_check and every stored blob decoded (slow on large archives)");

  std::string backup_dir, backup_out;
  CLI::App* backup = app.add_subcommand("backup", "a consistent copy of the archive, safe while the server runs");
  backup->add_option("--data-dir", backup_dir, "the server's data directory")->required();
  backup->add_option("--out", backup_out, "the backup file to write (must not exist)")->required();

  std::string restore_file, restore_dir;
  CLI::App* restore = app.add_subcommand("restore", "a new data directory from a backup file");
  restore->add_option("FILE", restore_file, "a file written by vlma-server backup")->required()->check(CLI::ExistingFile);
  restore->add_option("--data-dir", restore_dir, "the new data directory (must hold no archive)")->required();

  try {
    app.parse(argc, argv);
  } catch (const CLI::CallForHelp& e) {
    return app.exit(e);
  } catch (const CLI::CallForAllHelp& e) {
    return app.exit(e);
  } catch (const CLI::ParseError& e) {
    app.exit(e);  // prints "vlma-server: <what>, naming the option" and the usage hint
    return kExitUsage;
  }

  if (*create) return TokenCreate(token_dir, token_name, token_role, token_assets, expires);
  if (*list) return TokenList(token_dir);
  if (*revoke) return TokenRevoke(token_dir, token_name);
  if (*check) return Check(check_dir, full);
  if (*backup) return Backup(backup_dir, backup_out);
  if (*restore) return Restore(restore_file, restore_dir);
  o.data_dir = data_dir;
  o.auth.required = !insecure;
  t.enable_reflection = reflection || insecure;
  return Serve(serve);
}
