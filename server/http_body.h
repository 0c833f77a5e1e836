#pragma once
/// Complete (not streamed) HTTP response bodies of vlma-server, with the compression the
/// server controls: gzip at zlib level 1 for a compressible type (JSON, text, JavaScript,
/// SVG) from kMinCompressBytes up when the request's Accept-Encoding allows gzip, and never
/// brotli. cpp-httplib, left to itself, brotli-encodes every compressible body for a client
/// that accepts "br" (Chromium on localhost does) at quality 11: about 2 CPU-seconds per
/// megabyte, which made a 1.8 MB map tile take seconds. The body goes out with a
/// Content-Length through a content provider, which httplib sends as it is.
/// Thread safety: reentrant.

#include <cstddef>
#include <string>
#include <string_view>

namespace httplib {
struct Request;
struct Response;
}  // namespace httplib

namespace vlma::server {

inline constexpr size_t kMinCompressBytes = 1024;

/// True when an Accept-Encoding header value accepts gzip ("gzip", "gzip;q=0.5", "*"),
/// false for none, "identity", "gzip;q=0" or a list without it.
bool AcceptsGzip(std::string_view accept_encoding);

/// The gzip file (RFC 1952) of `data` at zlib level 1.
std::string Gzip(std::string_view data);

/// Sets res's body and Content-Type (and Content-Encoding: gzip, Vary: Accept-Encoding when
/// compressed, as described above). An empty body is sent empty.
void SetResponseBody(const httplib::Request& req, httplib::Response* res, std::string body,
                     const std::string& content_type);

}  // namespace vlma::server
