// The embedded web page (server/web_assets.h): every file of web/ is in the table with its
// type, served at / and /web/..., with ETag / 304 and the security headers.
#include "server/web_assets.h"

#include <gtest/gtest.h>
#include <httplib.h>

#include <fstream>
#include <sstream>
#include <thread>

namespace vlma::server {
namespace {

std::string ReadFile(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

TEST(WebAssets, TheTableHoldsTheFilesOfWebByteForByte) {
  const WebAsset* index = FindWebAsset("/");
  ASSERT_NE(index, nullptr);
  EXPECT_EQ(index->path, "/web/index.html");
  EXPECT_EQ(index->content_type, "text/html; charset=utf-8");
  EXPECT_EQ(index->data, ReadFile(VLMA_WEB_DIR "/index.html"));
  const WebAsset* app = FindWebAsset("/web/js/app.js");
  ASSERT_NE(app, nullptr);
  EXPECT_EQ(app->content_type, "text/javascript; charset=utf-8");
  EXPECT_EQ(app->data, ReadFile(VLMA_WEB_DIR "/js/app.js"));
  for (const WebAsset& a : WebAssets()) {
    EXPECT_EQ(a.path.substr(0, 5), "/web/");
    EXPECT_FALSE(a.data.empty()) << a.path;
    EXPECT_EQ(a.etag.front(), '"') << a.path;
  }
  EXPECT_EQ(FindWebAsset("/web/nope.js"), nullptr);
  EXPECT_EQ(FindWebAsset("/web/../server/web_assets.cpp"), nullptr);
}

class WebServer : public ::testing::Test {
 protected:
  void SetUp() override {
    AddWebRoutes(&server_);
    server_.Get(".*", [](const httplib::Request&, httplib::Response& res) {
      res.status = 404;
      res.set_content("{\"rest\":true}", "application/json");
    });
    port_ = server_.bind_to_any_port("127.0.0.1");
    ASSERT_GT(port_, 0);
    thread_ = std::thread([this] { server_.listen_after_bind(); });
    while (!server_.is_running()) std::this_thread::yield();
  }
  void TearDown() override {
    server_.stop();
    thread_.join();
  }
  httplib::Server server_;
  std::thread thread_;
  int port_ = 0;
};

TEST_F(WebServer, ServesThePageWithCachingAndSecurityHeaders) {
  httplib::Client c("127.0.0.1", port_);
  auto r = c.Get("/");
  ASSERT_TRUE(r);
  EXPECT_EQ(r->status, 200);
  EXPECT_EQ(r->get_header_value("Content-Type"), "text/html; charset=utf-8");
  EXPECT_NE(r->body.find("<script type=\"module\" src=\"/web/js/app.js\">"), std::string::npos);
  EXPECT_NE(r->get_header_value("Content-Security-Policy").find("default-src 'self'"), std::string::npos);
  EXPECT_EQ(r->get_header_value("X-Content-Type-Options"), "nosniff");
  EXPECT_EQ(r->get_header_value("Cache-Control"), "no-cache");
  const std::string etag = r->get_header_value("ETag");
  ASSERT_FALSE(etag.empty());
  auto again = c.Get("/", {{"If-None-Match", "\"other\", " + etag}});
  ASSERT_TRUE(again);
  EXPECT_EQ(again->status, 304);
  EXPECT_TRUE(again->body.empty());
  auto head = c.Head("/web/style.css");
  ASSERT_TRUE(head);
  EXPECT_EQ(head->status, 200);
  EXPECT_EQ(head->get_header_value("Content-Type"), "text/css; charset=utf-8");
  auto missing = c.Get("/web/missing.js");
  ASSERT_TRUE(missing);
  EXPECT_EQ(missing->status, 404);
  EXPECT_NE(missing->body.find("no such file"), std::string::npos);
  auto rest = c.Get("/v1/assets");
  ASSERT_TRUE(rest);
  EXPECT_EQ(rest->body, "{\"rest\":true}") << "other paths still reach the REST routes";
}

}  // namespace
}  // namespace vlma::server
