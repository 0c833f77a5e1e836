#include "io/covariance.h"

#include <algorithm>
#include <charconv>
#include <cmath>
#include <fstream>
#include <sstream>

#include "io/text.h"

namespace vlma {
namespace {

constexpr const char* kHeader =
    "stamp_ns,sigma_x_m,sigma_y_m,sigma_z_m,sigma_rx_deg,sigma_ry_deg,sigma_rz_deg,"
    "c00,c01,c02,c03,c04,c05,c11,c12,c13,c14,c15,c22,c23,c24,c25,c33,c34,c35,c44,c45,c55";
constexpr int kColumns = 28;

std::vector<std::string_view> SplitComma(std::string_view s) {
  std::vector<std::string_view> out;
  size_t start = 0;
  for (size_t i = 0; i <= s.size(); ++i) {
    if (i == s.size() || s[i] == ',') {
      out.push_back(io_internal::Trim(s.substr(start, i - start)));
      start = i + 1;
    }
  }
  return out;
}

}  // namespace

double PositionSigmaM(const Eigen::Matrix<double, 6, 6>& c) {
  return std::sqrt(std::max(0.0, c.topLeftCorner<3, 3>().trace() / 3.0));
}

double RotationSigmaDeg(const Eigen::Matrix<double, 6, 6>& c) {
  return std::sqrt(std::max(0.0, c.bottomRightCorner<3, 3>().trace() / 3.0)) * 180.0 / M_PI;
}

CovarianceSummary SummarizeCovariances(const std::vector<Eigen::Matrix<double, 6, 6>>& covariance) {
  CovarianceSummary out;
  if (covariance.empty()) return out;
  std::vector<double> m, d;
  for (const auto& c : covariance) {
    m.push_back(PositionSigmaM(c));
    d.push_back(RotationSigmaDeg(c));
  }
  out.max_sigma_m = *std::max_element(m.begin(), m.end());
  const auto mid = static_cast<std::ptrdiff_t>(m.size() / 2);
  std::nth_element(m.begin(), m.begin() + mid, m.end());
  std::nth_element(d.begin(), d.begin() + mid, d.end());
  out.median_sigma_m = m[static_cast<size_t>(mid)];
  out.median_sigma_deg = d[static_cast<size_t>(mid)];
  return out;
}

std::string FormatCovarianceCsv(const PoseCovariances& c) {
  std::ostringstream out;
  out << kHeader << "\n";
  out.precision(9);
  for (size_t i = 0; i < c.stamps.size() && i < c.covariance.size(); ++i) {
    const auto& m = c.covariance[i];
    out << c.stamps[i];
    for (int k = 0; k < 6; ++k) {
      const double s = std::sqrt(std::max(0.0, m(k, k)));
      out << ',' << (k < 3 ? s : s * 180.0 / M_PI);
    }
    for (int r = 0; r < 6; ++r) {
      for (int col = r; col < 6; ++col) out << ',' << m(r, col);
    }
    out << '\n';
  }
  return out.str();
}

Status WriteCovarianceCsv(const std::filesystem::path& path, const PoseCovariances& c) {
  if (c.stamps.size() != c.covariance.size()) {
    return InvalidArgument("cannot write '" + path.string() + "': " + std::to_string(c.stamps.size()) + " stamps, " +
                           std::to_string(c.covariance.size()) + " covariances");
  }
  std::ofstream f(path);
  f << FormatCovarianceCsv(c);
  if (!f) return Internal("cannot write '" + path.string() + "'");
  return Status::Ok();
}

Result<PoseCovariances> ParseCovarianceCsv(const std::string& text, const std::string& source) {
  PoseCovariances out;
  std::istringstream in(text);
  std::string line;
  int n = 0;
  bool header = false;
  while (std::getline(in, line)) {
    ++n;
    const std::string_view s = io_internal::Trim(line);
    if (s.empty() || s.front() == '#') continue;
    const auto cells = SplitComma(s);
    const std::string where = source + ":" + std::to_string(n);
    if (!header) {
      if (s != kHeader) return InvalidArgument(where + ": expected the header '" + std::string(kHeader) + "'");
      header = true;
      continue;
    }
    if (static_cast<int>(cells.size()) != kColumns) {
      return InvalidArgument(where + ": " + std::to_string(cells.size()) + " columns, expected " + std::to_string(kColumns));
    }
    TimeNs stamp = 0;
    const auto r = std::from_chars(cells[0].data(), cells[0].data() + cells[0].size(), stamp);
    if (r.ec != std::errc() || r.ptr != cells[0].data() + cells[0].size()) {
      return InvalidArgument(where + ": column stamp_ns: not an integer '" + std::string(cells[0]) + "'");
    }
    if (!out.stamps.empty() && stamp <= out.stamps.back()) return InvalidArgument(where + ": stamp_ns does not increase");
    Eigen::Matrix<double, 6, 6> m;
    int k = 7;
    for (int row = 0; row < 6; ++row) {
      for (int col = row; col < 6; ++col, ++k) {
        const std::string cell(cells[static_cast<size_t>(k)]);
        char* end = nullptr;
        const double v = std::strtod(cell.c_str(), &end);
        if (cell.empty() || end != cell.c_str() + cell.size() || !std::isfinite(v)) {
          return InvalidArgument(where + ": column " + std::to_string(k + 1) + ": not a finite number '" + cell + "'");
        }
        m(row, col) = m(col, row) = v;
      }
      if (m(row, row) < 0) return InvalidArgument(where + ": negative variance on the diagonal (" + std::to_string(row) + ")");
    }
    out.stamps.push_back(stamp);
    out.covariance.push_back(m);
  }
  if (!header) return InvalidArgument(source + ": empty (no header)");
  return out;
}

Result<PoseCovariances> ReadCovarianceCsv(const std::filesystem::path& path) {
  std::ifstream f(path);
  if (!f) return NotFound("cannot open '" + path.string() + "'");
  std::stringstream ss;
  ss << f.rdbuf();
  return ParseCovarianceCsv(ss.str(), path.string());
}

}  // namespace vlma
