#include "server/web_assets.h"

#include <httplib.h>

#include <algorithm>
#include <string>

#include "server/http_body.h"

namespace vlma::server {
namespace {

constexpr const char* kContentSecurityPolicy =
    "default-src 'self'; img-src 'self' data: blob:; style-src 'self'; script-src 'self'; connect-src 'self'; "
    "object-src 'none'; base-uri 'none'; frame-ancestors 'none'; form-action 'self'";

/// True when an If-None-Match header lists `etag` (or is "*").
bool Matches(const std::string& if_none_match, std::string_view etag) {
  if (if_none_match == "*") return true;
  size_t pos = 0;
  while (pos < if_none_match.size()) {
    size_t end = if_none_match.find(',', pos);
    if (end == std::string::npos) end = if_none_match.size();
    std::string_view tag(if_none_match.data() + pos, end - pos);
    while (!tag.empty() && tag.front() == ' ') tag.remove_prefix(1);
    while (!tag.empty() && tag.back() == ' ') tag.remove_suffix(1);
    if (tag.substr(0, 2) == "W/") tag.remove_prefix(2);
    if (tag == etag) return true;
    pos = end + 1;
  }
  return false;
}

void Serve(const httplib::Request& req, httplib::Response& res) {
  const WebAsset* asset = FindWebAsset(req.path);
  res.set_header("X-Content-Type-Options", "nosniff");
  if (asset == nullptr) {
    res.status = 404;
    res.set_content("no such file: " + req.path + "\n", "text/plain; charset=utf-8");
    return;
  }
  res.set_header("Cache-Control", "no-cache");
  res.set_header("ETag", std::string(asset->etag));
  res.set_header("Content-Security-Policy", kContentSecurityPolicy);
  res.set_header("Referrer-Policy", "no-referrer");
  if (Matches(req.get_header_value("If-None-Match"), asset->etag)) {
    res.status = 304;
    return;
  }
  SetResponseBody(req, &res, std::string(asset->data), std::string(asset->content_type));
}

}  // namespace

const WebAsset* FindWebAsset(std::string_view request_path) {
  if (request_path == "/" || request_path == "/index.html") request_path = "/web/index.html";
  const std::span<const WebAsset> assets = WebAssets();
  const auto it = std::find_if(assets.begin(), assets.end(), [&](const WebAsset& a) { return a.path == request_path; });
  return it == assets.end() ? nullptr : &*it;
}

void AddWebRoutes(httplib::Server* server) {
  server->Get("/", Serve);
  server->Get("/index.html", Serve);
  server->Get("/web/.*", Serve);
}

}  // namespace vlma::server
