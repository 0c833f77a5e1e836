// Response bodies (server/http_body.h): gzip at level 1 when accepted, never brotli (even
// for a client that offers br), sent with a Content-Length as they are.
#include "server/http_body.h"

#include <gtest/gtest.h>
#include <httplib.h>
#include <zlib.h>

#include <string>
#include <thread>

namespace vlma::server {
namespace {

std::string Gunzip(const std::string& data) {
  z_stream z{};
  EXPECT_EQ(inflateInit2(&z, 15 + 16), Z_OK);
  std::string out;
  char buf[1 << 14];
  z.next_in = reinterpret_cast<Bytef*>(const_cast<char*>(data.data()));
  z.avail_in = static_cast<uInt>(data.size());
  int rc = Z_OK;
  while (rc == Z_OK) {
    z.next_out = reinterpret_cast<Bytef*>(buf);
    z.avail_out = sizeof(buf);
    rc = inflate(&z, Z_NO_FLUSH);
    out.append(buf, sizeof(buf) - z.avail_out);
  }
  inflateEnd(&z);
  EXPECT_EQ(rc, Z_STREAM_END) << "not one complete gzip stream";
  return out;
}

TEST(HttpBody, AcceptEncodingIsReadWithItsWeights) {
  EXPECT_TRUE(AcceptsGzip("gzip"));
  EXPECT_TRUE(AcceptsGzip("gzip, deflate, br"));
  EXPECT_TRUE(AcceptsGzip("br;q=1.0, GZIP;q=0.5"));
  EXPECT_TRUE(AcceptsGzip("*"));
  EXPECT_TRUE(AcceptsGzip("x-gzip"));
  EXPECT_FALSE(AcceptsGzip(""));
  EXPECT_FALSE(AcceptsGzip("br"));
  EXPECT_FALSE(AcceptsGzip("identity"));
  EXPECT_FALSE(AcceptsGzip("gzip;q=0"));
  EXPECT_FALSE(AcceptsGzip("gzip; q=0.000, *"));
  EXPECT_FALSE(AcceptsGzip("*;q=0"));
  EXPECT_FALSE(AcceptsGzip("gzipped"));
}

TEST(HttpBody, GzipRoundTrips) {
  std::string text;
  for (int i = 0; i < 20000; ++i) text += "{\"i\":" + std::to_string(i) + "},";
  const std::string packed = Gzip(text);
  ASSERT_GE(packed.size(), 2u);
  EXPECT_EQ(static_cast<unsigned char>(packed[0]), 0x1f);
  EXPECT_EQ(static_cast<unsigned char>(packed[1]), 0x8b);
  EXPECT_LT(packed.size(), text.size() / 3);
  EXPECT_EQ(Gunzip(packed), text);
  EXPECT_EQ(Gunzip(Gzip("")), "");
}

class BodyServer : public ::testing::Test {
 protected:
  void SetUp() override {
    for (int i = 0; i < 5000; ++i) big_ += "{\"point\":" + std::to_string(i * 7919 % 10007) + "},";
    server_.Get("/big", [this](const httplib::Request& req, httplib::Response& res) {
      SetResponseBody(req, &res, big_, "application/json");
    });
    server_.Get("/small", [](const httplib::Request& req, httplib::Response& res) {
      SetResponseBody(req, &res, "{\"ok\":true}", "application/json");
    });
    server_.Get("/jpeg", [this](const httplib::Request& req, httplib::Response& res) {
      SetResponseBody(req, &res, big_, "image/jpeg");
    });
    server_.Get("/empty", [](const httplib::Request& req, httplib::Response& res) {
      SetResponseBody(req, &res, "", "application/json");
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
  httplib::Result Get(const std::string& path, const std::string& accept) {
    httplib::Client c("127.0.0.1", port_);
    c.set_decompress(false);  // see the bytes on the wire
    return accept.empty() ? c.Get(path.c_str()) : c.Get(path.c_str(), {{"Accept-Encoding", accept}});
  }
  std::string big_;
  httplib::Server server_;
  std::thread thread_;
  int port_ = 0;
};

TEST_F(BodyServer, ABrowserOfferingBrotliGetsGzip) {
  auto r = Get("/big", "gzip, deflate, br");
  ASSERT_TRUE(r);
  EXPECT_EQ(r->status, 200);
  EXPECT_EQ(r->get_header_value("Content-Encoding"), "gzip");
  EXPECT_EQ(r->get_header_value("Vary"), "Accept-Encoding");
  EXPECT_EQ(r->get_header_value("Content-Type"), "application/json");
  EXPECT_EQ(r->get_header_value("Content-Length"), std::to_string(r->body.size()));
  EXPECT_LT(r->body.size(), big_.size());
  EXPECT_EQ(Gunzip(r->body), big_);
}

TEST_F(BodyServer, OtherwiseTheBodyGoesOutAsItIs) {
  for (const char* accept : {"br", "", "identity", "gzip;q=0"}) {
    auto r = Get("/big", accept);
    ASSERT_TRUE(r) << accept;
    EXPECT_EQ(r->get_header_value("Content-Encoding"), "") << accept;
    EXPECT_EQ(r->body, big_) << accept;
  }
  auto small = Get("/small", "gzip, br");
  ASSERT_TRUE(small);
  EXPECT_EQ(small->get_header_value("Content-Encoding"), "") << "below kMinCompressBytes";
  EXPECT_EQ(small->body, "{\"ok\":true}");
  auto jpeg = Get("/jpeg", "gzip, br");
  ASSERT_TRUE(jpeg);
  EXPECT_EQ(jpeg->get_header_value("Content-Encoding"), "") << "not a compressible type";
  EXPECT_EQ(jpeg->body, big_);
  auto empty = Get("/empty", "gzip, br");
  ASSERT_TRUE(empty);
  EXPECT_EQ(empty->status, 200);
  EXPECT_EQ(empty->get_header_value("Content-Encoding"), "");
  EXPECT_TRUE(empty->body.empty());
}

}  // namespace
}  // namespace vlma::server
