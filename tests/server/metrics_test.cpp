#include "server/metrics.h"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <thread>
#include <vector>

namespace vlma::server {
namespace {

bool Contains(const std::string& haystack, const std::string& needle) {
  return haystack.find(needle) != std::string::npos;
}

TEST(Metrics, CounterRendersHelpTypeAndEscapedLabels) {
  MetricsRegistry r;
  Result<CounterFamily*> c = r.AddCounter("vlma_test_total", "Test\ncounter.", {"method", "code"});
  ASSERT_TRUE(c.ok()) << c.status().ToString();
  (*c)->Increment({"/a/B", "OK"});
  (*c)->Increment({"/a/B", "OK"}, 2);
  (*c)->Increment({"we\"ird\\", "NOT_FOUND"});
  (*c)->Increment({"only-one-label"});  // wrong arity: dropped
  (*c)->Increment({"/a/B", "OK"}, -5);  // negative: ignored
  EXPECT_EQ((*c)->Value({"/a/B", "OK"}), 3);
  const std::string text = r.RenderPrometheus();
  EXPECT_TRUE(Contains(text, "# HELP vlma_test_total Test\\ncounter.\n")) << text;
  EXPECT_TRUE(Contains(text, "# TYPE vlma_test_total counter\n")) << text;
  EXPECT_TRUE(Contains(text, "vlma_test_total{method=\"/a/B\",code=\"OK\"} 3\n")) << text;
  EXPECT_TRUE(Contains(text, "vlma_test_total{method=\"we\\\"ird\\\\\",code=\"NOT_FOUND\"} 1\n"))
      << text;
  EXPECT_FALSE(Contains(text, "only-one-label"));
}

TEST(Metrics, HistogramBucketsAreCumulative) {
  MetricsRegistry r;
  Result<HistogramFamily*> h = r.AddHistogram("lat_seconds", "Latency.", {"m"}, {0.1, 1});
  ASSERT_TRUE(h.ok());
  (*h)->Observe({"x"}, 0.05);
  (*h)->Observe({"x"}, 0.1);  // le is inclusive
  (*h)->Observe({"x"}, 0.5);
  (*h)->Observe({"x"}, 7);
  EXPECT_EQ((*h)->Count({"x"}), 4u);
  EXPECT_DOUBLE_EQ((*h)->Sum({"x"}), 7.65);
  const std::string text = r.RenderPrometheus();
  EXPECT_TRUE(Contains(text, "# TYPE lat_seconds histogram\n"));
  EXPECT_TRUE(Contains(text, "lat_seconds_bucket{m=\"x\",le=\"0.1\"} 2\n")) << text;
  EXPECT_TRUE(Contains(text, "lat_seconds_bucket{m=\"x\",le=\"1\"} 3\n")) << text;
  EXPECT_TRUE(Contains(text, "lat_seconds_bucket{m=\"x\",le=\"+Inf\"} 4\n")) << text;
  EXPECT_TRUE(Contains(text, "lat_seconds_sum{m=\"x\"} 7.65\n")) << text;
  EXPECT_TRUE(Contains(text, "lat_seconds_count{m=\"x\"} 4\n")) << text;
}

TEST(Metrics, GaugesAndCallbackGauges) {
  MetricsRegistry r;
  Result<GaugeFamily*> g = r.AddGauge("queue_depth", "Jobs queued.", {});
  ASSERT_TRUE(g.ok());
  (*g)->Set({}, 5);
  (*g)->Add({}, -2);
  EXPECT_EQ((*g)->Value({}), 3);
  double archive = 1234;
  ASSERT_TRUE(r.AddCallbackGauge("archive_bytes", "Archive size.", [&] { return archive; }).ok());
  archive = 4096;
  const std::string text = r.RenderPrometheus();
  EXPECT_TRUE(Contains(text, "queue_depth 3\n")) << text;
  EXPECT_TRUE(Contains(text, "# TYPE archive_bytes gauge\narchive_bytes 4096\n")) << text;
  // Families come out sorted by name.
  EXPECT_LT(text.find("archive_bytes"), text.find("queue_depth"));
}

TEST(Metrics, RegistrationRules) {
  MetricsRegistry r;
  Result<CounterFamily*> a = r.AddCounter("x_total", "X.", {"a"});
  Result<CounterFamily*> b = r.AddCounter("x_total", "X again.", {"a"});
  ASSERT_TRUE(a.ok() && b.ok());
  EXPECT_EQ(*a, *b);  // same family
  EXPECT_EQ(r.AddCounter("x_total", "X.", {"b"}).status().code(), StatusCode::kAlreadyExists);
  EXPECT_EQ(r.AddGauge("x_total", "X.", {"a"}).status().code(), StatusCode::kAlreadyExists);
  EXPECT_EQ(r.AddCallbackGauge("x_total", "X.", [] { return 1.0; }).code(),
            StatusCode::kAlreadyExists);
  EXPECT_EQ(r.AddCounter("1bad", "", {}).status().code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(r.AddCounter("ok", "", {"bad-label"}).status().code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(r.AddCounter("ok", "", {"__reserved"}).status().code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(r.AddCounter("ok", "", {"a", "a"}).status().code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(r.AddHistogram("h", "", {"le"}).status().code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(r.AddHistogram("h", "", {}, {1, 1}).status().code(), StatusCode::kInvalidArgument);
  ASSERT_TRUE(r.AddHistogram("h", "", {}, {1, 2}).ok());
  EXPECT_EQ(r.AddHistogram("h", "", {}, {1, 3}).status().code(), StatusCode::kAlreadyExists);
}

TEST(Metrics, ConcurrentIncrementsAreNotLost) {
  MetricsRegistry r;
  CounterFamily* c = *r.AddCounter("hits_total", "Hits.", {"t"});
  HistogramFamily* h = *r.AddHistogram("h_seconds", "H.", {});
  std::vector<std::thread> threads;
  for (int t = 0; t < 4; ++t) {
    threads.emplace_back([&, t] {
      for (int i = 0; i < 1000; ++i) {
        c->Increment({t % 2 == 0 ? "even" : "odd"});
        h->Observe({}, 0.001 * i);
        if (i % 100 == 0) (void)r.RenderPrometheus();
      }
    });
  }
  for (auto& th : threads) th.join();
  EXPECT_EQ(c->Value({"even"}) + c->Value({"odd"}), 4000);
  EXPECT_EQ(h->Count({}), 4000u);
}

TEST(Metrics, ValueFormatting) {
  EXPECT_EQ(FormatMetricValue(1), "1");
  EXPECT_EQ(FormatMetricValue(0.25), "0.25");
  EXPECT_EQ(FormatMetricValue(1e21), "1e+21");
  EXPECT_EQ(FormatMetricValue(std::numeric_limits<double>::infinity()), "+Inf");
  EXPECT_EQ(FormatMetricValue(-std::numeric_limits<double>::infinity()), "-Inf");
  EXPECT_EQ(FormatMetricValue(std::nan("")), "NaN");
}

TEST(Metrics, RpcMetricsRecordsBothFamilies) {
  MetricsRegistry r;
  Result<RpcMetrics> m = RpcMetrics::Register(&r);
  ASSERT_TRUE(m.ok());
  m->Record("grpc", "/p.S/M", "OK", 0.002);
  EXPECT_EQ(m->requests->Value({"grpc", "/p.S/M", "OK"}), 1);
  EXPECT_EQ(m->duration->Count({"grpc", "/p.S/M"}), 1u);
  ASSERT_TRUE(RpcMetrics::Register(&r).ok());  // idempotent
  RpcMetrics none;
  none.Record("grpc", "/p.S/M", "OK", 1);  // no-op, no crash
}

}  // namespace
}  // namespace vlma::server
