#pragma once
/// The web page (web/): its files are compiled into vlma-server at build time
/// (server/web_embed.cmake writes them into a byte table), so the server needs no files,
/// no CDN and no second web server, and nothing is fetched at run time.
///
/// URLs: GET /            -> /web/index.html
///       GET /web/<path>  -> the file web/<path>
/// Replies carry the file's content type, an ETag (If-None-Match answers 304),
/// Cache-Control: no-cache, and a Content-Security-Policy that allows only this origin
/// (no inline script, no other hosts), X-Content-Type-Options: nosniff and
/// Referrer-Policy: no-referrer. Unknown /web/ paths are 404 (plain text). The page's data
/// comes from the REST API like any other client's (same routes, same authorization).
/// Thread safety: the table is immutable; the handlers are reentrant.

#include <span>
#include <string_view>

namespace httplib {
class Server;
}

namespace vlma::server {

struct WebAsset {
  std::string_view path;          ///< URL path, "/web/app.js"
  std::string_view content_type;  ///< "text/javascript; charset=utf-8", ...
  std::string_view data;          ///< the file's bytes
  std::string_view etag;          ///< quoted strong ETag
};

/// Every embedded file (generated).
std::span<const WebAsset> WebAssets();

/// The file a request path names ("/" is /web/index.html), nullptr if none.
const WebAsset* FindWebAsset(std::string_view request_path);

/// Registers GET (and so HEAD) handlers for "/" and "/web/..." on `server`; call before
/// any catch-all route.
void AddWebRoutes(httplib::Server* server);

}  // namespace vlma::server
