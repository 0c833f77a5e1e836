#include "server/metrics.h"

#include <algorithm>
#include <charconv>
#include <cmath>

namespace vlma::server {
namespace {

bool IsNameChar(char c, bool first, bool allow_colon) {
  const bool alpha = (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || c == '_';
  if (alpha || (allow_colon && c == ':')) return true;
  return !first && c >= '0' && c <= '9';
}

bool ValidName(const std::string& name, bool allow_colon) {
  if (name.empty()) return false;
  for (size_t i = 0; i < name.size(); ++i) {
    if (!IsNameChar(name[i], i == 0, allow_colon)) return false;
  }
  return true;
}

Status ValidateNames(const std::string& name, const std::vector<std::string>& labels,
                     bool histogram) {
  if (!ValidName(name, true)) return InvalidArgument("bad metric name '" + name + "'");
  for (const std::string& l : labels) {
    if (!ValidName(l, false) || l.rfind("__", 0) == 0 || (histogram && l == "le")) {
      return InvalidArgument("metric " + name + ": bad label name '" + l + "'");
    }
  }
  std::vector<std::string> sorted = labels;
  std::sort(sorted.begin(), sorted.end());
  if (std::adjacent_find(sorted.begin(), sorted.end()) != sorted.end()) {
    return InvalidArgument("metric " + name + ": duplicate label name");
  }
  return Status::Ok();
}

Status ValidateBounds(const std::string& name, const std::vector<double>& bounds) {
  for (size_t i = 0; i < bounds.size(); ++i) {
    if (!std::isfinite(bounds[i]) || (i > 0 && bounds[i] <= bounds[i - 1])) {
      return InvalidArgument("histogram " + name + ": bounds must be finite and increasing");
    }
  }
  return Status::Ok();
}

/// Label values escape backslash, double quote and newline; help text the first and last.
std::string Escape(const std::string& s, bool quote) {
  std::string out;
  out.reserve(s.size());
  for (char c : s) {
    if (c == '\\') {
      out += "\\\\";
    } else if (c == '\n') {
      out += "\\n";
    } else if (quote && c == '"') {
      out += "\\\"";
    } else {
      out += c;
    }
  }
  return out;
}

void AppendSample(std::string* out, const std::string& name, const std::string& labels,
                  double value) {
  *out += name;
  *out += labels;
  *out += ' ';
  *out += FormatMetricValue(value);
  *out += '\n';
}

}  // namespace

std::string FormatMetricValue(double value) {
  if (std::isnan(value)) return "NaN";
  if (std::isinf(value)) return value > 0 ? "+Inf" : "-Inf";
  char buf[64];
  auto [end, ec] = std::to_chars(buf, buf + sizeof(buf), value);
  if (ec != std::errc()) return "NaN";
  return std::string(buf, end);
}

std::vector<double> DefaultLatencyBounds() {
  return {0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10, 30, 60, 300};
}

// ---- MetricFamily ------------------------------------------------------------------------

std::string MetricFamily::LabelText(const LabelValues& values, const std::string& extra) const {
  if (label_names_.empty() && extra.empty()) return {};
  std::string s = "{";
  for (size_t i = 0; i < label_names_.size(); ++i) {
    if (i > 0) s += ',';
    s += label_names_[i] + "=\"" + Escape(values[i], true) + "\"";
  }
  if (!extra.empty()) {
    if (!label_names_.empty()) s += ',';
    s += extra;
  }
  s += '}';
  return s;
}

void MetricFamily::RenderHeader(std::string* out) const {
  *out += "# HELP " + name_ + " " + Escape(help_, false) + "\n";
  *out += "# TYPE " + name_ + " " + type() + "\n";
}

// ---- Counter / gauge -----------------------------------------------------------------------

void CounterFamily::Increment(const LabelValues& labels, double delta) {
  if (!Arity(labels) || !(delta >= 0)) return;
  std::lock_guard lock(mu_);
  values_[labels] += delta;
}

double CounterFamily::Value(const LabelValues& labels) const {
  std::lock_guard lock(mu_);
  auto it = values_.find(labels);
  return it == values_.end() ? 0.0 : it->second;
}

void CounterFamily::Render(std::string* out) const {
  RenderHeader(out);
  std::lock_guard lock(mu_);
  for (const auto& [labels, value] : values_) AppendSample(out, name(), LabelText(labels), value);
}

void GaugeFamily::Set(const LabelValues& labels, double value) {
  if (!Arity(labels)) return;
  std::lock_guard lock(mu_);
  values_[labels] = value;
}

void GaugeFamily::Add(const LabelValues& labels, double delta) {
  if (!Arity(labels)) return;
  std::lock_guard lock(mu_);
  values_[labels] += delta;
}

double GaugeFamily::Value(const LabelValues& labels) const {
  std::lock_guard lock(mu_);
  auto it = values_.find(labels);
  return it == values_.end() ? 0.0 : it->second;
}

void GaugeFamily::Render(std::string* out) const {
  RenderHeader(out);
  std::lock_guard lock(mu_);
  for (const auto& [labels, value] : values_) AppendSample(out, name(), LabelText(labels), value);
}

void CallbackGaugeFamily::Render(std::string* out) const {
  RenderHeader(out);
  AppendSample(out, name(), {}, read_ ? read_() : 0.0);
}

// ---- Histogram -----------------------------------------------------------------------------

void HistogramFamily::Observe(const LabelValues& labels, double value) {
  if (!Arity(labels) || std::isnan(value)) return;
  const size_t bucket = static_cast<size_t>(
      std::lower_bound(bounds_.begin(), bounds_.end(), value) - bounds_.begin());
  std::lock_guard lock(mu_);
  Series& s = series_[labels];
  if (s.buckets.empty()) s.buckets.assign(bounds_.size() + 1, 0);
  ++s.buckets[bucket];
  ++s.count;
  s.sum += value;
}

std::uint64_t HistogramFamily::Count(const LabelValues& labels) const {
  std::lock_guard lock(mu_);
  auto it = series_.find(labels);
  return it == series_.end() ? 0 : it->second.count;
}

double HistogramFamily::Sum(const LabelValues& labels) const {
  std::lock_guard lock(mu_);
  auto it = series_.find(labels);
  return it == series_.end() ? 0.0 : it->second.sum;
}

void HistogramFamily::Render(std::string* out) const {
  RenderHeader(out);
  std::lock_guard lock(mu_);
  for (const auto& [labels, s] : series_) {
    std::uint64_t cumulative = 0;
    for (size_t i = 0; i <= bounds_.size(); ++i) {
      cumulative += s.buckets[i];
      const std::string le = i < bounds_.size() ? FormatMetricValue(bounds_[i]) : "+Inf";
      AppendSample(out, name() + "_bucket", LabelText(labels, "le=\"" + le + "\""),
                   static_cast<double>(cumulative));
    }
    AppendSample(out, name() + "_sum", LabelText(labels), s.sum);
    AppendSample(out, name() + "_count", LabelText(labels), static_cast<double>(s.count));
  }
}

// ---- Registry ------------------------------------------------------------------------------

template <class F, class... Args>
Result<F*> MetricsRegistry::Add(const std::string& name, const std::string& help,
                                const std::vector<std::string>& label_names, Args&&... args) {
  std::lock_guard lock(mu_);
  auto it = families_.find(name);
  if (it != families_.end()) {
    auto* existing = dynamic_cast<F*>(it->second.get());
    if (existing == nullptr || existing->label_names() != label_names) {
      return AlreadyExists("metric " + name + " is registered with another type or labels");
    }
    return existing;
  }
  auto family = std::make_shared<F>(name, help, label_names, std::forward<Args>(args)...);
  F* raw = family.get();
  families_.emplace(name, std::move(family));
  return raw;
}

Result<CounterFamily*> MetricsRegistry::AddCounter(const std::string& name, const std::string& help,
                                                   const std::vector<std::string>& label_names) {
  VLMA_RETURN_IF_ERROR(ValidateNames(name, label_names, false));
  return Add<CounterFamily>(name, help, label_names);
}

Result<GaugeFamily*> MetricsRegistry::AddGauge(const std::string& name, const std::string& help,
                                               const std::vector<std::string>& label_names) {
  VLMA_RETURN_IF_ERROR(ValidateNames(name, label_names, false));
  return Add<GaugeFamily>(name, help, label_names);
}

Result<HistogramFamily*> MetricsRegistry::AddHistogram(const std::string& name,
                                                       const std::string& help,
                                                       const std::vector<std::string>& label_names,
                                                       std::vector<double> bounds) {
  VLMA_RETURN_IF_ERROR(ValidateNames(name, label_names, true));
  VLMA_RETURN_IF_ERROR(ValidateBounds(name, bounds));
  Result<HistogramFamily*> h = Add<HistogramFamily>(name, help, label_names, bounds);
  if (h.ok() && (*h)->bounds() != bounds) {
    return AlreadyExists("histogram " + name + " is registered with other bounds");
  }
  return h;
}

Status MetricsRegistry::AddCallbackGauge(const std::string& name, const std::string& help,
                                         std::function<double()> read) {
  VLMA_RETURN_IF_ERROR(ValidateNames(name, {}, false));
  std::lock_guard lock(mu_);
  if (families_.count(name) != 0) return AlreadyExists("metric " + name + " is registered");
  families_.emplace(name, std::make_shared<CallbackGaugeFamily>(name, help, std::move(read)));
  return Status::Ok();
}

std::string MetricsRegistry::RenderPrometheus() const {
  std::vector<std::shared_ptr<MetricFamily>> families;
  {
    std::lock_guard lock(mu_);
    for (const auto& [name, family] : families_) families.push_back(family);
  }
  std::string out;
  for (const auto& family : families) family->Render(&out);
  return out;
}

// ---- RpcMetrics ----------------------------------------------------------------------------

Result<RpcMetrics> RpcMetrics::Register(MetricsRegistry* registry) {
  RpcMetrics m;
  VLMA_ASSIGN_OR_RETURN(m.requests,
                        registry->AddCounter("vlma_rpc_requests_total",
                                             "RPCs finished, by transport, method and gRPC code.",
                                             {"transport", "method", "code"}));
  VLMA_ASSIGN_OR_RETURN(m.duration,
                        registry->AddHistogram("vlma_rpc_duration_seconds",
                                               "RPC latency in seconds, by transport and method.",
                                               {"transport", "method"}));
  return m;
}

void RpcMetrics::Record(const std::string& transport, const std::string& method,
                        const std::string& code, double seconds) const {
  if (requests != nullptr) requests->Increment({transport, method, code});
  if (duration != nullptr) duration->Observe({transport, method}, seconds);
}

}  // namespace vlma::server
