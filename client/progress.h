#pragma once
/// Live progress lines on stderr, drawn only when stderr is a terminal: a transfer bar
/// (bytes, MB/s, ETA) and a job line (stage, percent, message). Redraws at most ~10 times
/// a second. Thread-compatible.

#include <chrono>
#include <cstdint>
#include <string>

namespace vlma::cli {

bool StderrIsTerminal();

/// One transfer line, e.g.
/// "upload  [##########..........]  48%  512.0 MB / 1.07 GB  38.2 MB/s  ETA 0:15".
/// `total` 0: unknown (no bar, no ETA). `rate` in bytes/s (<= 0: unknown).
std::string FormatTransferLine(const std::string& label, std::uint64_t done, std::uint64_t total, double rate);

/// "job 12  register  [#####...............]  25%  matching 40 candidates".
std::string FormatJobLine(std::int64_t job_id, const std::string& stage, double percent, const std::string& message);

class TransferProgress {
 public:
  /// `start` bytes are already done (a resumed upload): excluded from the rate.
  TransferProgress(std::string label, std::uint64_t total, std::uint64_t start, bool enabled);
  void Update(std::uint64_t done);
  /// Draws the final state and ends the line (no-op if nothing was drawn).
  void Finish();
  /// Bytes per second since construction.
  double Rate() const;
  /// Ends the current line so that a message can follow on its own line.
  void Clear();

 private:
  void Draw();

  std::string label_;
  std::uint64_t total_, start_, done_;
  bool enabled_, drawn_ = false;
  std::size_t last_len_ = 0;
  std::chrono::steady_clock::time_point t0_, last_draw_{};
};

class JobProgress {
 public:
  explicit JobProgress(bool enabled) : enabled_(enabled) {}
  void Update(std::int64_t job_id, const std::string& stage, double percent, const std::string& message);
  void Finish();

 private:
  bool enabled_, drawn_ = false;
  std::size_t last_len_ = 0;
};

}  // namespace vlma::cli
