#pragma once
/// What vlma-server's HTTP listener accepts before routing a request (server/transport.h
/// runs ScreenRequest as httplib's pre-routing handler). Pure functions; thread-safe.
///
/// Refused, with a JSON error body ({"code","status","message"}):
///  * Host not among the allowed hosts (403): the loopback names, the listen address, the
///    --public-host names; port ignored, case-insensitive. Stops DNS rebinding. /healthz
///    is exempt (probes use any address).
///  * Origin neither the server's own (scheme://Host) nor an allowed origin (403); allowed
///    cross origins get Access-Control-Allow-Origin, and OPTIONS preflights are answered
///    (204) for them.
///  * Request framing that proxies and servers may read differently (400): more than one
///    Content-Length, Content-Length beside Transfer-Encoding, a transfer coding other
///    than a single "chunked", a Content-Length that is not a decimal number, a body on
///    GET or HEAD.
///  * POST, PUT and PATCH whose Content-Type is not application/json (415): HTML forms
///    and "simple" cross-site requests (text/plain) cannot reach the API.
///  * A declared Content-Length above the body limit (413); chunked bodies are counted as
///    they arrive by the body reader (ReadLimitedBody).

#include <httplib.h>

#include <cstddef>
#include <string>
#include <vector>

namespace vlma::server {

struct RequestPolicy {
  std::vector<std::string> allowed_hosts;    ///< lower case, without ports
  std::vector<std::string> allowed_origins;  ///< exact "scheme://host[:port]"
  size_t max_body_bytes = 64 << 20;
  bool tls = false;  ///< the listener is HTTPS (the server's own origin is https://Host)
};

/// The hosts always allowed beside `public_hosts`: localhost, 127.0.0.1, ::1, and
/// `listen_host` unless it is a wildcard (0.0.0.0, ::).
std::vector<std::string> AllowedHosts(const std::string& listen_host, const std::vector<std::string>& public_hosts);

/// true: the request was answered here (refused, or a preflight); `res` holds the answer.
/// Otherwise CORS headers may have been added to `res` for the handler's answer.
/// `close`: set when the connection must close after the answer (a body may follow).
bool ScreenRequest(const RequestPolicy& policy, const httplib::Request& req, httplib::Response& res, bool* close);

/// Reads the body through httplib's content reader into *body, at most `limit` bytes.
/// Returns 0 when read, 413 when it is larger (reading stops), 400 when it broke off.
int ReadLimitedBody(const httplib::ContentReader& reader, size_t limit, std::string* body);

}  // namespace vlma::server
