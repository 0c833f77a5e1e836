#include "server/http_body.h"

#include <httplib.h>
#include <zlib.h>

#include <algorithm>
#include <cctype>
#include <memory>
#include <stdexcept>

namespace vlma::server {
namespace {

std::string_view Trim(std::string_view s) {
  while (!s.empty() && std::isspace(static_cast<unsigned char>(s.front()))) s.remove_prefix(1);
  while (!s.empty() && std::isspace(static_cast<unsigned char>(s.back()))) s.remove_suffix(1);
  return s;
}

bool EqualsNoCase(std::string_view a, std::string_view b) {
  return a.size() == b.size() && std::equal(a.begin(), a.end(), b.begin(), [](char x, char y) {
           return std::tolower(static_cast<unsigned char>(x)) == std::tolower(static_cast<unsigned char>(y));
         });
}

/// The types httplib would compress, and text/*.
bool Compressible(std::string_view content_type) {
  const std::string_view type = Trim(content_type.substr(0, content_type.find(';')));
  if (type.size() > 5 && EqualsNoCase(type.substr(0, 5), "text/")) return !EqualsNoCase(type, "text/event-stream");
  for (std::string_view t : {"application/json", "application/javascript", "image/svg+xml", "application/xml"}) {
    if (EqualsNoCase(type, t)) return true;
  }
  return false;
}

}  // namespace

bool AcceptsGzip(std::string_view header) {
  bool star = false, gzip = false, gzip_named = false;
  while (!header.empty()) {
    const size_t comma = header.find(',');
    std::string_view item = header.substr(0, comma);
    header = comma == std::string_view::npos ? std::string_view{} : header.substr(comma + 1);
    std::string_view coding = Trim(item.substr(0, item.find(';')));
    bool zero = false;
    if (const size_t semi = item.find(';'); semi != std::string_view::npos) {
      std::string_view param = Trim(item.substr(semi + 1));
      if (param.size() >= 2 && (param[0] == 'q' || param[0] == 'Q') && param[1] == '=') {
        const std::string_view q = Trim(param.substr(2));
        zero = !q.empty() && std::all_of(q.begin(), q.end(), [](char c) { return c == '0' || c == '.'; });
      }
    }
    if (EqualsNoCase(coding, "gzip") || EqualsNoCase(coding, "x-gzip")) {
      gzip_named = true;
      gzip = !zero;
    } else if (coding == "*") {
      star = !zero;
    }
  }
  return gzip_named ? gzip : star;
}

std::string Gzip(std::string_view data) {
  z_stream z{};
  // windowBits 15 + 16: a gzip header and trailer.
  if (deflateInit2(&z, 1, Z_DEFLATED, 15 + 16, 8, Z_DEFAULT_STRATEGY) != Z_OK) throw std::runtime_error("deflateInit2 failed");
  std::string out(deflateBound(&z, static_cast<uLong>(data.size())), '\0');
  z.next_in = reinterpret_cast<Bytef*>(const_cast<char*>(data.data()));
  z.avail_in = static_cast<uInt>(data.size());
  z.next_out = reinterpret_cast<Bytef*>(out.data());
  z.avail_out = static_cast<uInt>(out.size());
  const int rc = deflate(&z, Z_FINISH);
  out.resize(z.total_out);
  deflateEnd(&z);
  if (rc != Z_STREAM_END) throw std::runtime_error("deflate did not finish");
  return out;
}

void SetResponseBody(const httplib::Request& req, httplib::Response* res, std::string body,
                     const std::string& content_type) {
  if (body.empty()) {
    res->set_content(std::string(), content_type);
    return;
  }
  if (Compressible(content_type)) {
    res->set_header("Vary", "Accept-Encoding");
    // uInt sizes: bodies past 4 GiB go out as they are.
    if (body.size() >= kMinCompressBytes && body.size() < (size_t{1} << 32) &&
        AcceptsGzip(req.get_header_value("Accept-Encoding"))) {
      body = Gzip(body);
      res->set_header("Content-Encoding", "gzip");
    }
  }
  auto data = std::make_shared<const std::string>(std::move(body));
  res->set_content_provider(data->size(), content_type,
                            [data](size_t offset, size_t length, httplib::DataSink& sink) {
                              return sink.write(data->data() + offset, std::min(length, data->size() - offset));
                            });
}

}  // namespace vlma::server
