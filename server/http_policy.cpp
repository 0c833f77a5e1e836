#include "server/http_policy.h"

#include <algorithm>
#include <cctype>

#include "server/status_map.h"

namespace vlma::server {
namespace {

std::string Lower(std::string s) {
  std::transform(s.begin(), s.end(), s.begin(), [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  return s;
}

std::string Trim(const std::string& s) {
  const size_t a = s.find_first_not_of(" \t");
  if (a == std::string::npos) return {};
  return s.substr(a, s.find_last_not_of(" \t") - a + 1);
}

/// "host:port", "[v6]:port", "host" -> lower-case host without brackets and port.
std::string HostPart(const std::string& value) {
  std::string v = Lower(Trim(value));
  if (!v.empty() && v[0] == '[') {
    const size_t close = v.find(']');
    return close == std::string::npos ? v : v.substr(1, close - 1);
  }
  const size_t colon = v.find(':');
  if (colon != std::string::npos && v.find(':', colon + 1) == std::string::npos) v.resize(colon);
  return v;
}

bool Refuse(httplib::Response& res, int http, grpc::StatusCode code, const std::string& message) {
  res.status = http;
  res.set_content(JsonErrorBody(code, message), "application/json");
  return true;
}

bool IsDigits(const std::string& s) {
  return !s.empty() && s.size() <= 19 && std::all_of(s.begin(), s.end(), [](unsigned char c) { return std::isdigit(c); });
}

bool MayHaveBody(const std::string& method) {
  return method == "POST" || method == "PUT" || method == "PATCH" || method == "DELETE";
}

void AddCors(httplib::Response& res, const std::string& origin) {
  res.set_header("Access-Control-Allow-Origin", origin);
  res.set_header("Vary", "Origin");
}

}  // namespace

std::vector<std::string> AllowedHosts(const std::string& listen_host, const std::vector<std::string>& public_hosts) {
  std::vector<std::string> hosts = {"localhost", "127.0.0.1", "::1"};
  const std::string listen = HostPart(listen_host);
  if (!listen.empty() && listen != "0.0.0.0" && listen != "::") hosts.push_back(listen);
  for (const std::string& h : public_hosts) hosts.push_back(HostPart(h));
  return hosts;
}

bool ScreenRequest(const RequestPolicy& policy, const httplib::Request& req, httplib::Response& res, bool* close) {
  *close = MayHaveBody(req.method) || req.has_header("Content-Length") || req.has_header("Transfer-Encoding");
  // Framing first: nothing else may be trusted when proxies could split the stream differently.
  const size_t lengths = req.get_header_value_count("Content-Length");
  const size_t codings = req.get_header_value_count("Transfer-Encoding");
  if (lengths > 1) return Refuse(res, 400, grpc::StatusCode::INVALID_ARGUMENT, "more than one Content-Length header");
  if (lengths == 1 && codings > 0) {
    return Refuse(res, 400, grpc::StatusCode::INVALID_ARGUMENT, "Content-Length together with Transfer-Encoding");
  }
  if (codings > 1 || (codings == 1 && Lower(Trim(req.get_header_value("Transfer-Encoding"))) != "chunked")) {
    return Refuse(res, 400, grpc::StatusCode::INVALID_ARGUMENT,
                  "unsupported Transfer-Encoding (only a single 'chunked' is accepted)");
  }
  const std::string length = Trim(req.get_header_value("Content-Length"));
  if (lengths == 1 && !IsDigits(length)) {
    return Refuse(res, 400, grpc::StatusCode::INVALID_ARGUMENT, "Content-Length is not a decimal number");
  }
  const bool has_body = codings == 1 || (lengths == 1 && std::stoull(length) > 0);
  if (has_body && (req.method == "GET" || req.method == "HEAD")) {
    return Refuse(res, 400, grpc::StatusCode::INVALID_ARGUMENT, req.method + " requests take no body");
  }

  // Who is asking: Host (DNS rebinding) and Origin (cross-site pages).
  if (req.path != "/healthz" && req.has_header("Host")) {
    const std::string host = HostPart(req.get_header_value("Host"));
    if (std::find(policy.allowed_hosts.begin(), policy.allowed_hosts.end(), host) == policy.allowed_hosts.end()) {
      return Refuse(res, 403, grpc::StatusCode::PERMISSION_DENIED,
                    "Host '" + host + "' is not served here (start the server with --public-host " + host + ")");
    }
  }
  if (req.has_header("Origin")) {
    const std::string origin = Trim(req.get_header_value("Origin"));
    const std::string own = std::string(policy.tls ? "https://" : "http://") + Lower(Trim(req.get_header_value("Host")));
    const bool same = Lower(origin) == own;
    const bool listed =
        std::find(policy.allowed_origins.begin(), policy.allowed_origins.end(), origin) != policy.allowed_origins.end();
    if (!same && !listed) {
      return Refuse(res, 403, grpc::StatusCode::PERMISSION_DENIED,
                    "Origin '" + origin + "' may not call this server (start it with --allowed-origin " + origin + ")");
    }
    if (listed) AddCors(res, origin);
    if (req.method == "OPTIONS") {
      res.status = 204;
      res.set_header("Access-Control-Allow-Methods", "GET, POST, PUT, PATCH, DELETE");
      res.set_header("Access-Control-Allow-Headers", "Authorization, Content-Type, X-Request-Id");
      res.set_header("Access-Control-Max-Age", "600");
      return true;
    }
  }

  // What it sends.
  if (req.method == "POST" || req.method == "PUT" || req.method == "PATCH") {
    const std::string type = Lower(Trim(req.get_header_value("Content-Type")));
    const std::string media = Trim(type.substr(0, type.find(';')));
    if (media != "application/json") {
      res.set_header("Accept", "application/json");
      return Refuse(res, 415, grpc::StatusCode::INVALID_ARGUMENT,
                    "request bodies must be Content-Type: application/json, got '" + type + "'");
    }
  }
  if (lengths == 1 && std::stoull(length) > policy.max_body_bytes) {
    return Refuse(res, 413, grpc::StatusCode::RESOURCE_EXHAUSTED,
                  "request body of " + length + " bytes is larger than the limit of " +
                      std::to_string(policy.max_body_bytes) + " bytes");
  }
  *close = false;
  return false;
}

int ReadLimitedBody(const httplib::ContentReader& reader, size_t limit, std::string* body) {
  bool too_big = false;
  const bool ok = reader([&](const char* data, size_t n) {
    if (body->size() + n > limit) {
      too_big = true;
      return false;
    }
    body->append(data, n);
    return true;
  });
  if (too_big) return 413;
  return ok ? 0 : 400;
}

}  // namespace vlma::server
