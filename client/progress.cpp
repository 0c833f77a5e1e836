#include "client/progress.h"

#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdio>

#include "client/format.h"

namespace vlma::cli {
namespace {

constexpr std::size_t kBarWidth = 20;
constexpr auto kRedrawEvery = std::chrono::milliseconds(100);

std::string Bar(double fraction) {
  const auto filled = static_cast<std::size_t>(std::clamp(fraction, 0.0, 1.0) * kBarWidth);
  std::string bar(kBarWidth + 2, '.');
  bar.front() = '[';
  bar.back() = ']';
  std::fill_n(bar.begin() + 1, filled, '#');
  return bar;
}

std::string Percent(double percent) {
  char buf[16];
  std::snprintf(buf, sizeof buf, "%3.0f%%", std::clamp(percent, 0.0, 100.0));
  return buf;
}

/// Writes `line` over the current terminal line, blanking what a longer line left.
void Overwrite(const std::string& line, std::size_t* last_len) {
  const std::size_t pad = *last_len > line.size() ? *last_len - line.size() : 0;
  std::fprintf(stderr, "\r%s%s", line.c_str(), std::string(pad, ' ').c_str());
  std::fflush(stderr);
  *last_len = line.size();
}

}  // namespace

bool StderrIsTerminal() { return isatty(STDERR_FILENO) == 1; }

std::string FormatTransferLine(const std::string& label, std::uint64_t done, std::uint64_t total, double rate) {
  std::string line = label;
  if (total > 0) {
    const double f = static_cast<double>(done) / static_cast<double>(total);
    line += "  " + Bar(f) + " " + Percent(100 * f) + "  " + FormatBytes(done) + " / " + FormatBytes(total);
  } else {
    line += "  " + FormatBytes(done);
  }
  if (rate > 0) {
    line += "  " + FormatFixed(rate / 1e6, 1) + " MB/s";
    if (total > done) line += "  ETA " + FormatDuration(static_cast<double>(total - done) / rate);
  }
  return line;
}

std::string FormatJobLine(std::int64_t job_id, const std::string& stage, double percent, const std::string& message) {
  std::string line = "job " + std::to_string(job_id) + "  " + (stage.empty() ? "queued" : stage) + "  " +
                     Bar(percent / 100) + " " + Percent(percent);
  if (!message.empty() && message != stage) line += "  " + message.substr(0, 60);
  return line;
}

TransferProgress::TransferProgress(std::string label, std::uint64_t total, std::uint64_t start, bool enabled)
    : label_(std::move(label)), total_(total), start_(start), done_(start), enabled_(enabled),
      t0_(std::chrono::steady_clock::now()) {}

double TransferProgress::Rate() const {
  const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0_).count();
  return s > 0.2 ? static_cast<double>(done_ - std::min(done_, start_)) / s : 0.0;
}

void TransferProgress::Update(std::uint64_t done) {
  done_ = done;
  if (!enabled_) return;
  const auto now = std::chrono::steady_clock::now();
  if (drawn_ && now - last_draw_ < kRedrawEvery) return;
  last_draw_ = now;
  Draw();
}

void TransferProgress::Draw() {
  Overwrite(FormatTransferLine(label_, done_, total_, Rate()), &last_len_);
  drawn_ = true;
}

void TransferProgress::Finish() {
  if (!enabled_) return;
  Draw();
  std::fputc('\n', stderr);
  drawn_ = false;
}

void TransferProgress::Clear() {
  if (!enabled_ || !drawn_) return;
  std::fputc('\n', stderr);
  drawn_ = false;
  last_len_ = 0;
}

void JobProgress::Update(std::int64_t job_id, const std::string& stage, double percent, const std::string& message) {
  if (!enabled_) return;
  Overwrite(FormatJobLine(job_id, stage, percent, message), &last_len_);
  drawn_ = true;
}

void JobProgress::Finish() {
  if (!enabled_ || !drawn_) return;
  std::fputc('\n', stderr);
  drawn_ = false;
}

}  // namespace vlma::cli
