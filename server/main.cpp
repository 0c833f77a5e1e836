// vlma-server: the session archive server (gRPC + REST/JSON) over DATA_DIR/archive.db.
#include <malloc.h>
#include <pthread.h>
#include <signal.h>

#include <algorithm>
#include <cerrno>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>
#include <thread>

#include "server/service.h"
#include "server/transport.h"

namespace {

using vlma::server::AlignmentServiceImpl;
using vlma::server::ServerOptions;
using vlma::server::Transport;
using vlma::server::TransportOptions;

constexpr int kExitOk = 0;       ///< clean shutdown after SIGINT / SIGTERM
constexpr int kExitFailure = 1;  ///< cannot open the data dir / archive, cannot bind, ...
constexpr int kExitUsage = 2;    ///< bad command line

void Usage(FILE* to) {
  std::fprintf(to,
               "usage: vlma-server --data-dir DIR [--grpc ADDR] [--http ADDR] [--workers N]\n"
               "                   [--max-upload-bytes N] [--max-chunk-bytes N]\n"
               "\n"
               "Serves vlma.v1.AlignmentService over gRPC and REST/JSON, archiving sessions in\n"
               "DIR/archive.db (DIR is created if missing).\n"
               "\n"
               "  --data-dir DIR          archive, uploads and staging directory (required)\n"
               "  --grpc ADDR             gRPC listener host:port (default 127.0.0.1:50051; port 0 = any)\n"
               "  --http ADDR             REST, /healthz, /metrics listener (default 127.0.0.1:8080;\n"
               "                          port 0 = any; \"\" = none)\n"
               "  --workers N             alignment worker threads (default 1)\n"
               "  --max-upload-bytes N    largest upload (tar) accepted, bytes (default 8 GiB)\n"
               "  --max-chunk-bytes N     largest upload chunk, bytes (default 4 MiB)\n"
               "  --help                  this text\n"
               "\n"
               "Once both listeners are bound it prints one line to stdout:\n"
               "  vlma-server listening grpc=HOST:PORT http=HOST:PORT\n"
               "SIGINT / SIGTERM: stop accepting, let in-flight calls finish (5 s), stop the\n"
               "workers (a running alignment job ends INTERRUPTED), exit.\n"
               "\n"
               "Exit status: 0 clean shutdown, 1 start-up or run-time failure, 2 usage error.\n");
}

bool ParseUnsigned(const char* text, std::uint64_t* out) {
  if (!text || !*text) return false;
  char* end = nullptr;
  errno = 0;
  const unsigned long long v = std::strtoull(text, &end, 10);
  if (errno != 0 || *end != '\0' || text[0] == '-') return false;
  *out = v;
  return true;
}

std::string Endpoint(const std::string& address, int port) {
  std::string host;
  int ignored = 0;
  if (!vlma::server::ParseHostPort(address, &host, &ignored).ok()) host = "?";
  std::string out;
  const bool v6 = host.find(':') != std::string::npos;
  if (v6) out.push_back('[');
  out.append(host);
  if (v6) out.push_back(']');
  out.push_back(':');
  out.append(std::to_string(port));
  return out;
}

}  // namespace

int main(int argc, char** argv) {
  // Alignment jobs allocate and free multi-megabyte aggregates continually; keep freed
  // memory in the heap instead of unmapping it (page faults were ~10 % of the CPU time).
  mallopt(M_MMAP_THRESHOLD, 64 << 20);
  mallopt(M_TRIM_THRESHOLD, 256 << 20);
  ServerOptions options;
  TransportOptions transport;
  for (int i = 1; i < argc; ++i) {
    const std::string arg = argv[i];
    const auto value = [&]() -> const char* {
      if (i + 1 >= argc) {
        std::fprintf(stderr, "vlma-server: %s needs a value\n", arg.c_str());
        std::exit(kExitUsage);
      }
      return argv[++i];
    };
    std::uint64_t n = 0;
    if (arg == "--help" || arg == "-h") {
      Usage(stdout);
      return kExitOk;
    } else if (arg == "--data-dir") {
      options.data_dir = value();
    } else if (arg == "--grpc") {
      transport.grpc_address = value();
    } else if (arg == "--http") {
      transport.http_address = value();
    } else if (arg == "--workers") {
      if (!ParseUnsigned(value(), &n) || n < 1 || n > 64) {
        std::fprintf(stderr, "vlma-server: --workers must be 1..64\n");
        return kExitUsage;
      }
      options.workers = static_cast<int>(n);
    } else if (arg == "--max-upload-bytes") {
      if (!ParseUnsigned(value(), &n) || n == 0) {
        std::fprintf(stderr, "vlma-server: --max-upload-bytes must be a positive integer\n");
        return kExitUsage;
      }
      options.max_upload_bytes = n;
    } else if (arg == "--max-chunk-bytes") {
      if (!ParseUnsigned(value(), &n) || n == 0) {
        std::fprintf(stderr, "vlma-server: --max-chunk-bytes must be a positive integer\n");
        return kExitUsage;
      }
      options.max_chunk_bytes = n;
    } else {
      std::fprintf(stderr, "vlma-server: unknown argument '%s'\n", arg.c_str());
      Usage(stderr);
      return kExitUsage;
    }
  }
  if (options.data_dir.empty()) {
    std::fprintf(stderr, "vlma-server: --data-dir is required\n");
    Usage(stderr);
    return kExitUsage;
  }
  if (vlma::Status s = options.Validate(); !s.ok()) {
    std::fprintf(stderr, "vlma-server: %s\n", s.ToString().c_str());
    return kExitUsage;
  }
  // A chunk must fit in a gRPC message (plus its envelope).
  transport.max_message_bytes = std::max<size_t>(transport.max_message_bytes, options.max_chunk_bytes + (1u << 20));
  transport.max_request_body_bytes =
      std::max<size_t>(transport.max_request_body_bytes, options.max_chunk_bytes * 2 + (1u << 20));  // base64

  // Signals are taken by one thread with sigwait; every other thread inherits the mask.
  sigset_t signals;
  sigemptyset(&signals);
  sigaddset(&signals, SIGINT);
  sigaddset(&signals, SIGTERM);
  pthread_sigmask(SIG_BLOCK, &signals, nullptr);

  auto service = AlignmentServiceImpl::Create(options);
  if (!service.ok()) {
    std::fprintf(stderr, "vlma-server: %s\n", service.status().ToString().c_str());
    return kExitFailure;
  }
  vlma::server::MetricsRegistry metrics;
  if (vlma::Status s = (*service)->RegisterMetrics(&metrics); !s.ok()) {
    std::fprintf(stderr, "vlma-server: %s\n", s.ToString().c_str());
    return kExitFailure;
  }
  auto server = Transport::Start(transport, service->get(), &metrics);
  if (!server.ok()) {
    std::fprintf(stderr, "vlma-server: %s\n", server.status().ToString().c_str());
    return kExitFailure;
  }
  std::string line = "vlma-server listening grpc=" + (*server)->grpc_target();
  if (!transport.http_address.empty()) line += " http=" + Endpoint(transport.http_address, (*server)->http_port());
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
