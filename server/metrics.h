#pragma once
/// A small metrics registry for vlma-server: counters, gauges (set or read from a
/// callback at scrape time) and histograms, each a family of series keyed by label
/// values, rendered in the Prometheus text exposition format 0.0.4.
/// Thread safety: every method of every class here may be called from any thread.
/// Ownership: the registry owns its families; a family pointer stays valid for the
/// registry's lifetime.

#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include "core/status.h"

namespace vlma::server {

/// Label values of one series, in the order of the family's label names.
using LabelValues = std::vector<std::string>;

/// Shared base of the families: name, help and label names.
class MetricFamily {
 public:
  virtual ~MetricFamily() = default;
  const std::string& name() const { return name_; }
  const std::string& help() const { return help_; }
  const std::vector<std::string>& label_names() const { return label_names_; }
  /// "counter", "gauge" or "histogram".
  virtual const char* type() const = 0;
  /// Appends this family's "# HELP", "# TYPE" and sample lines to *out.
  virtual void Render(std::string* out) const = 0;

 protected:
  MetricFamily(std::string name, std::string help, std::vector<std::string> label_names)
      : name_(std::move(name)), help_(std::move(help)), label_names_(std::move(label_names)) {}
  /// True when `values` has one value per label name (else the sample is dropped).
  bool Arity(const LabelValues& values) const { return values.size() == label_names_.size(); }
  /// `{a="x",b="y"}` (empty when there are no labels); `extra` is appended as a last label
  /// (e.g. le="0.5") when non-empty.
  std::string LabelText(const LabelValues& values, const std::string& extra = {}) const;
  void RenderHeader(std::string* out) const;

 private:
  std::string name_, help_;
  std::vector<std::string> label_names_;
};

/// Monotonic counters. Increment with a wrong number of label values is a programming
/// error: the sample is dropped.
class CounterFamily final : public MetricFamily {
 public:
  CounterFamily(std::string name, std::string help, std::vector<std::string> label_names)
      : MetricFamily(std::move(name), std::move(help), std::move(label_names)) {}
  /// Adds delta (>= 0; negative deltas are ignored).
  void Increment(const LabelValues& labels, double delta = 1.0);
  /// Current value; 0 for a series never incremented.
  double Value(const LabelValues& labels) const;
  const char* type() const override { return "counter"; }
  void Render(std::string* out) const override;

 private:
  mutable std::mutex mu_;
  std::map<LabelValues, double> values_;
};

/// Gauges: values that go up and down.
class GaugeFamily final : public MetricFamily {
 public:
  GaugeFamily(std::string name, std::string help, std::vector<std::string> label_names)
      : MetricFamily(std::move(name), std::move(help), std::move(label_names)) {}
  void Set(const LabelValues& labels, double value);
  void Add(const LabelValues& labels, double delta);
  double Value(const LabelValues& labels) const;
  const char* type() const override { return "gauge"; }
  void Render(std::string* out) const override;

 private:
  mutable std::mutex mu_;
  std::map<LabelValues, double> values_;
};

/// A label-less gauge whose value a callback returns at every scrape (e.g. archive
/// size). The callback runs on the scraping thread, without any registry lock held, and
/// must be thread-safe and fast; whatever it reads must outlive the registry.
class CallbackGaugeFamily final : public MetricFamily {
 public:
  CallbackGaugeFamily(std::string name, std::string help, std::function<double()> read)
      : MetricFamily(std::move(name), std::move(help), {}), read_(std::move(read)) {}
  const char* type() const override { return "gauge"; }
  void Render(std::string* out) const override;

 private:
  std::function<double()> read_;
};

/// Cumulative histograms over fixed upper bounds (plus +Inf).
class HistogramFamily final : public MetricFamily {
 public:
  /// `bounds`: strictly increasing finite upper bounds (checked by the registry).
  HistogramFamily(std::string name, std::string help, std::vector<std::string> label_names,
                  std::vector<double> bounds)
      : MetricFamily(std::move(name), std::move(help), std::move(label_names)),
        bounds_(std::move(bounds)) {}
  void Observe(const LabelValues& labels, double value);
  /// Observations of one series so far.
  std::uint64_t Count(const LabelValues& labels) const;
  double Sum(const LabelValues& labels) const;
  const std::vector<double>& bounds() const { return bounds_; }
  const char* type() const override { return "histogram"; }
  void Render(std::string* out) const override;

 private:
  struct Series {
    std::vector<std::uint64_t> buckets;  ///< per bound, non-cumulative; last = +Inf
    std::uint64_t count = 0;
    double sum = 0;
  };
  std::vector<double> bounds_;
  mutable std::mutex mu_;
  std::map<LabelValues, Series> series_;
};

/// Latency buckets in seconds, 1 ms .. 5 min.
std::vector<double> DefaultLatencyBounds();

/// Owns the metric families and renders them all.
class MetricsRegistry {
 public:
  /// Registers a family or returns the one already registered under `name` when its
  /// type and label names are the same. INVALID_ARGUMENT for a bad metric or label name
  /// (Prometheus: [a-zA-Z_:][a-zA-Z0-9_:]*, labels [a-zA-Z_][a-zA-Z0-9_]*, no "__"
  /// prefix, no "le" on histograms) or bad bounds; ALREADY_EXISTS when the name is taken
  /// by a different type or label set.
  Result<CounterFamily*> AddCounter(const std::string& name, const std::string& help,
                                    const std::vector<std::string>& label_names);
  Result<GaugeFamily*> AddGauge(const std::string& name, const std::string& help,
                                const std::vector<std::string>& label_names);
  Result<HistogramFamily*> AddHistogram(const std::string& name, const std::string& help,
                                        const std::vector<std::string>& label_names,
                                        std::vector<double> bounds = DefaultLatencyBounds());
  /// ALREADY_EXISTS if the name is taken (callback gauges are never shared).
  Status AddCallbackGauge(const std::string& name, const std::string& help,
                          std::function<double()> read);

  /// All families, sorted by name, in text format 0.0.4 (content type
  /// "text/plain; version=0.0.4; charset=utf-8").
  std::string RenderPrometheus() const;

 private:
  template <class F, class... Args>
  Result<F*> Add(const std::string& name, const std::string& help,
                 const std::vector<std::string>& label_names, Args&&... args);

  mutable std::mutex mu_;
  std::map<std::string, std::shared_ptr<MetricFamily>> families_;
};

/// The request metrics both transports record (and a service may record for work it
/// does outside an RPC):
///   vlma_rpc_requests_total{transport, method, code}   counter
///   vlma_rpc_duration_seconds{transport, method}       histogram, seconds
/// transport is "grpc" or "rest", method the full gRPC method ("/vlma.v1.X/Y"), code
/// the gRPC status name ("OK", "NOT_FOUND", ...). A default-constructed RpcMetrics
/// records nothing. Copyable handle; the registry must outlive it.
struct RpcMetrics {
  static Result<RpcMetrics> Register(MetricsRegistry* registry);
  void Record(const std::string& transport, const std::string& method, const std::string& code,
              double seconds) const;

  CounterFamily* requests = nullptr;
  HistogramFamily* duration = nullptr;
};

/// Content type of RenderPrometheus() output.
inline constexpr const char* kPrometheusContentType = "text/plain; version=0.0.4; charset=utf-8";

/// Sample value as Prometheus writes it: shortest round-trip decimal, "+Inf", "-Inf", "NaN".
std::string FormatMetricValue(double value);

}  // namespace vlma::server
