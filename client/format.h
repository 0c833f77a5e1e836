#pragma once
/// Human output of the remote commands: aligned text tables and value formatting.
/// Pure; thread-compatible.

#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

namespace vlma::cli {

/// A text table: a header row and data rows, columns separated by two spaces, padded to
/// the widest cell (bytes); right-aligned columns for numbers. No trailing spaces.
class Table {
 public:
  struct Column {
    std::string header;
    bool right = false;  ///< right-align (numbers)
  };
  explicit Table(std::vector<Column> columns);
  /// Missing cells are empty, extra cells are an error caught in debug builds. Cells are
  /// made Printable (they hold names and messages from the server).
  void AddRow(std::vector<std::string> cells);
  std::size_t rows() const { return rows_.size(); }
  std::string ToString() const;

 private:
  std::vector<Column> columns_;
  std::vector<std::vector<std::string>> rows_;
};

/// `text` safe to print on a terminal: C0 and C1 control characters (ESC, CR, BEL, ...),
/// DEL, bidirectional overrides and isolates (U+202A-U+202E, U+2066-U+2069) and bytes that
/// are not UTF-8 become visible escapes ("\x1b", "\u202e"); other UTF-8 is kept.
std::string Printable(std::string_view text);

/// "812 B", "1.5 KB", "12.3 MB", "2.10 GB" (powers of 1000).
std::string FormatBytes(std::uint64_t bytes);
/// UTC "YYYY-MM-DD HH:MM:SS"; "-" when seconds and nanos are both 0 (an unset Timestamp).
std::string FormatUtc(std::int64_t seconds, std::int32_t nanos = 0);
/// "0:07", "12:34", "1:02:03"; "-" for negative or non-finite values.
std::string FormatDuration(double seconds);
/// Session-clock nanoseconds as seconds with 3 decimals ("1714558953.123").
std::string FormatStamp(std::int64_t ns);
/// Fixed-point with `decimals` digits.
std::string FormatFixed(double v, int decimals);
/// "SESSION_STATE_NO_OVERLAP" with prefix "SESSION_STATE_" -> "no_overlap".
std::string ShortEnumName(const std::string& full, const std::string& prefix);

}  // namespace vlma::cli
