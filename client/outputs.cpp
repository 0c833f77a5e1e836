#include "client/outputs.h"

#include <cmath>
#include <fstream>
#include <iomanip>
#include <sstream>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "core/se3.h"
#include "io/covariance.h"

namespace vlma::cli {
namespace {

const char* StatusName(AlignmentResult::Status s) {
  return s == AlignmentResult::Status::kAligned ? "aligned" : "no_overlap";
}

std::string PoseJson(const Pose& T) {
  std::ostringstream s;
  s << std::setprecision(10) << "{\"translation\": [" << T.translation().x() << ", " << T.translation().y() << ", "
    << T.translation().z() << "], \"rotation_deg\": " << RotationAngleDeg(T)
    << ", \"yaw_deg\": " << Yaw(T.linear()) * 180.0 / M_PI << ", \"matrix\": [";
  for (int r = 0; r < 4; ++r) {
    s << (r ? ", " : "") << "[";
    for (int c = 0; c < 4; ++c) s << (c ? ", " : "") << T.matrix()(r, c);
    s << "]";
  }
  return s.str() + "]}";
}

std::string Escape(const std::string& in) {
  std::string out;
  for (char ch : in) {
    if (ch == '"' || ch == '\\') out += '\\';
    if (ch == '\n') {
      out += "\\n";
      continue;
    }
    out += ch;
  }
  return out;
}

}  // namespace

Status WriteMatchesCsv(const std::filesystem::path& path, const AlignmentResult& r) {
  std::ofstream f(path);
  f << "target_time_ns,reference_time_ns,bow_score,lidar_retrieved,verified,matches,inliers,inlier_ratio,sc_distance,"
       "sc_yaw_deg,lpr_pass,depth_votes,depth_agreeing,depth_guess,registered,guess_correction_m,gicp_iterations,fitness_mean_m,fitness_inlier_ratio,fitness_pass,"
       "best_for_target,filter_inlier,tx,ty,tz,yaw_deg,verdict\n";
  f << std::setprecision(6);
  for (const auto& c : r.candidates) {
    f << c.target_time << ',' << c.reference_time << ',' << c.bow_score << ',' << c.lidar_retrieved << ',' << c.verified << ',' << c.matches << ','
      << c.inliers << ',' << c.inlier_ratio << ',' << c.sc_distance << ',' << c.sc_yaw_deg << ',' << c.lpr_pass << ','
      << c.depth_votes << ',' << c.depth_agreeing << ',' << c.depth_guess << ',' << c.registered << ',' << c.guess_correction_m << ',' << c.gicp_iterations << ',' << c.fitness_mean << ',' << c.fitness_inlier_ratio << ','
      << c.fitness_pass << ',' << c.best_for_target << ',' << c.filter_inlier << ',' << c.T_ref_target.translation().x()
      << ',' << c.T_ref_target.translation().y() << ',' << c.T_ref_target.translation().z() << ','
      << Yaw(c.T_ref_target.linear()) * 180.0 / M_PI << ',' << c.verdict << '\n';
  }
  if (!f) return Internal("cannot write " + path.string());
  return Status::Ok();
}

Status WriteReportJson(const std::filesystem::path& path, const AlignmentResult& r, const std::string& reference,
                       const std::string& target) {
  std::ostringstream j;
  j << std::setprecision(10);
  j << "{\n  \"status\": \"" << StatusName(r.status) << "\",\n  \"message\": \"" << Escape(r.message) << "\",\n";
  j << "  \"method\": \"" << MethodName(r.method) << "\",\n";
  j << "  \"reference\": \"" << Escape(reference) << "\",\n  \"target\": \"" << Escape(target) << "\",\n";
  j << "  \"counts\": {\"reference_keyframes\": " << r.reference_keyframes << ", \"target_queries\": " << r.target_queries
    << ", \"vocabulary_words\": " << r.vocabulary_words << ", \"candidates\": " << r.candidates.size()
    << ", \"relative_poses\": " << r.relative.size() << "},\n";
  j << "  \"stages\": [";
  for (size_t i = 0; i < r.stages.size(); ++i) {
    const auto& s = r.stages[i];
    j << (i ? ", " : "") << "\n    {\"name\": \"" << s.name << "\", \"in\": " << s.in << ", \"out\": " << s.out
      << ", \"time_ms\": " << s.time_ms << "}";
  }
  j << "\n  ],\n  \"total_time_ms\": " << r.total_ms << ",\n";
  if (r.status == AlignmentResult::Status::kAligned) {
    const auto& p = r.spline.parameters();
    j << "  \"transform\": {\"kind\": \"" << (r.spline.is_constant() ? "rigid" : "spline")
      << "\", \"control_poses\": " << p.control_poses.size() << ", \"knot_spacing_s\": "
      << r.spline_summary.knot_spacing_s << ", \"valid_begin_ns\": " << p.valid_begin << ", \"valid_end_ns\": "
      << p.valid_end << ",\n    \"T_ref_target_first\": " << PoseJson(r.spline.Evaluate(p.valid_begin))
      << ",\n    \"T_ref_target_last\": " << PoseJson(r.spline.Evaluate(p.valid_end)) << ",\n    \"knots\": [";
    for (size_t i = 0; i < p.control_poses.size(); ++i) {
      j << (i ? ", " : "") << "\n      {\"t_ns\": " << (i < p.knot_times.size() ? p.knot_times[i] : 0)
        << ", \"T\": " << PoseJson(p.control_poses[i]) << "}";
    }
    j << "]},\n  \"spline_fit\": {\"converged\": " << (r.spline_summary.converged ? "true" : "false")
      << ", \"iterations\": " << r.spline_summary.iterations << ", \"initial_cost\": " << r.spline_summary.initial_cost
      << ", \"final_cost\": " << r.spline_summary.final_cost << ", \"time_ms\": " << r.spline_summary.time_ms << "},\n";
    const SupportSummary& s = r.support_summary;
    j << "  \"support\": {\"supported\": " << s.supported << ", \"extrapolated\": " << s.extrapolated
      << ", \"unsupported\": " << s.unsupported << ", \"supported_fraction\": " << s.supported_fraction()
      << ", \"max_gap_s\": " << (std::isfinite(s.max_gap_s) ? s.max_gap_s : -1.0) << "},\n";
    const PoseUncertaintySummary& u = r.uncertainty;
    j << "  \"uncertainty\": {\"valid\": " << (u.valid ? "true" : "false") << ", \"estimated\": "
      << (u.estimated ? "true" : "false") << ", \"registration_sigma_m\": " << u.registration_sigma_m
      << ", \"registration_sigma_deg\": " << u.registration_sigma_deg << ", \"translation_inflation\": "
      << u.translation_inflation << ", \"rotation_inflation\": " << u.rotation_inflation
      << ", \"median_sigma_m\": " << u.median_sigma_m << ", \"max_sigma_m\": " << u.max_sigma_m
      << ", \"time_ms\": " << u.time_ms << "}\n";
  } else {
    j << "  \"transform\": null\n";
  }
  j << "}\n";
  std::ofstream f(path);
  f << j.str();
  if (!f) return Internal("cannot write " + path.string());
  return Status::Ok();
}

Status WriteRelativeTrajectory(const std::filesystem::path& path, const AlignmentResult& r) {
  Trajectory t;
  for (const auto& m : r.relative) {
    if (!t.stamps.empty() && m.target_time <= t.stamps.back()) continue;
    t.stamps.push_back(m.target_time);
    t.poses.push_back(m.T_ref_target);
  }
  return WriteTum(path, t);
}

Status WritePoseSupportCsv(const std::filesystem::path& path, const AlignmentResult& r) {
  std::ofstream f(path);
  f << "target_time_s,status,gap_s,sigma_m\n" << std::setprecision(15);
  for (size_t i = 0; i < r.support.size() && i < r.aligned.size(); ++i) {
    const PoseSupport& s = r.support[i];
    f << ToSeconds(r.aligned.stamps[i]) << ',' << SupportStatusName(s.status) << ','
      << (std::isfinite(s.gap_s) ? s.gap_s : -1.0) << ',';
    if (!std::isnan(s.sigma_m)) f << s.sigma_m;
    f << '\n';
  }
  if (!f) return Internal("cannot write " + path.string());
  return Status::Ok();
}

Status WriteCovarianceCsv(const std::filesystem::path& path, const AlignmentResult& r) {
  PoseCovariances c;
  c.stamps = r.aligned.stamps;
  c.covariance = r.covariance;
  if (c.covariance.size() != c.stamps.size()) {
    return Internal("alignment has " + std::to_string(c.covariance.size()) + " covariances for " +
                    std::to_string(c.stamps.size()) + " aligned poses");
  }
  return vlma::WriteCovarianceCsv(path, c);
}

Status WriteMergedMap(const std::filesystem::path& path, const PointCloud& ref, const PointCloud& tgt) {
  PointCloud merged;
  std::vector<std::array<unsigned char, 3>> colors;
  for (const auto& p : ref.points) {
    merged.points.push_back(p);
    colors.push_back({120, 190, 120});
  }
  for (const auto& p : tgt.points) {
    merged.points.push_back(p);
    colors.push_back({60, 110, 230});
  }
  return WritePly(path, merged, PlyEncoding::kBinaryLittleEndian, &colors);
}

namespace {

/// A top-down (x right, y up) raster of the given positions' bounds plus a 10 m margin,
/// 1400 px wide, with a legend strip below.
class TopDown {
 public:
  explicit TopDown(const std::vector<const Trajectory*>& extent) {
    Eigen::Vector2d lo(1e18, 1e18), hi(-1e18, -1e18);
    for (const Trajectory* t : extent) {
      for (const auto& T : t->poses) {
        lo = lo.cwiseMin(T.translation().head<2>());
        hi = hi.cwiseMax(T.translation().head<2>());
      }
    }
    if (lo.x() > hi.x()) lo = hi = Eigen::Vector2d::Zero();
    lo_ = lo - Eigen::Vector2d(10, 10);
    hi = hi + Eigen::Vector2d(10, 10);
    const double scale = kWidth / std::max(hi.x() - lo_.x(), 1.0);
    height_ = std::clamp(static_cast<int>((hi.y() - lo_.y()) * scale), 200, 2400);
    s_ = std::min(scale, height_ / std::max(hi.y() - lo_.y(), 1.0));
    img_ = cv::Mat(height_ + 60, kWidth, CV_8UC3, cv::Scalar(255, 255, 255));
  }
  cv::Point Px(const Eigen::Vector3d& p) const {
    return {static_cast<int>((p.x() - lo_.x()) * s_), height_ - static_cast<int>((p.y() - lo_.y()) * s_)};
  }
  void Map(const PointCloud& map) {
    for (size_t i = 0; i < map.size(); i += 3) {
      const cv::Point q = Px(map.points[i].cast<double>());
      if (q.x >= 0 && q.y >= 0 && q.x < kWidth && q.y < height_) img_.at<cv::Vec3b>(q) = cv::Vec3b(190, 190, 190);
    }
  }
  void Path(const Trajectory& t, const cv::Scalar& color, int thickness) {
    for (size_t i = 1; i < t.size(); ++i) {
      cv::line(img_, Px(t.poses[i - 1].translation()), Px(t.poses[i].translation()), color, thickness, cv::LINE_AA);
    }
  }
  void Dot(const Eigen::Vector3d& p, const cv::Scalar& color) { cv::circle(img_, Px(p), 4, color, 2, cv::LINE_AA); }
  /// Legend entry `k` (4 per row).
  void Legend(int k, const cv::Scalar& c, const std::string& text) {
    const int x = 10 + (k % 4) * 340, y = height_ + 20 + (k / 4) * 20;
    cv::line(img_, {x, y}, {x + 30, y}, c, 3);
    cv::putText(img_, text, {x + 36, y + 5}, cv::FONT_HERSHEY_SIMPLEX, 0.5, cv::Scalar(0, 0, 0), 1, cv::LINE_AA);
  }
  void Caption(const std::string& text) {
    cv::putText(img_, text + "; 10 m = " + std::to_string(static_cast<int>(10 * s_)) + " px", {10, height_ + 50},
                cv::FONT_HERSHEY_SIMPLEX, 0.5, cv::Scalar(0, 0, 0), 1, cv::LINE_AA);
  }
  Status Write(const std::filesystem::path& path) const {
    if (!cv::imwrite(path.string(), img_)) return Internal("cannot write " + path.string());
    return Status::Ok();
  }

 private:
  static constexpr int kWidth = 1400;
  Eigen::Vector2d lo_;
  int height_ = 0;
  double s_ = 1;
  cv::Mat img_;
};

}  // namespace

Status WriteAlignmentFigure(const std::filesystem::path& path, const PointCloud& ref_map, const Trajectory& ref,
                            const Trajectory& before, const AlignmentResult& r) {
  TopDown fig({&ref, &before, &r.aligned});
  fig.Map(ref_map);
  fig.Path(ref, cv::Scalar(60, 160, 60), 2);
  fig.Path(before, cv::Scalar(80, 80, 220), 1);
  fig.Path(r.aligned, cv::Scalar(220, 110, 40), 2);
  for (const auto& m : r.relative) {
    if (auto tp = r.aligned.At(m.target_time); tp.ok()) fig.Dot(tp->translation(), cv::Scalar(0, 190, 255));
  }
  fig.Legend(0, cv::Scalar(60, 160, 60), "reference trajectory");
  fig.Legend(1, cv::Scalar(80, 80, 220), "target before");
  fig.Legend(2, cv::Scalar(220, 110, 40), "target aligned");
  fig.Legend(3, cv::Scalar(0, 190, 255), "accepted matches");
  std::ostringstream info;
  info << MethodName(r.method) << ": " << StatusName(r.status) << ", " << r.relative.size() << " relative poses";
  fig.Caption(info.str());
  return fig.Write(path);
}

Status WriteTrajectoriesFigure(const std::filesystem::path& path, const std::vector<LabelledTrajectory>& trajectories,
                               const PointCloud* map, const std::string& caption) {
  static const cv::Scalar kColors[] = {{60, 160, 60}, {220, 110, 40}, {80, 80, 220}, {0, 160, 220},
                                       {160, 60, 160}, {40, 40, 40}, {0, 200, 120}, {200, 0, 120}};
  std::vector<const Trajectory*> extent;
  for (const auto& t : trajectories) extent.push_back(&t.trajectory);
  TopDown fig(extent);
  if (map) fig.Map(*map);
  for (size_t i = 0; i < trajectories.size(); ++i) {
    const cv::Scalar& c = kColors[i % std::size(kColors)];
    fig.Path(trajectories[i].trajectory, c, 2);
    fig.Legend(static_cast<int>(i), c, trajectories[i].label);
  }
  fig.Caption(caption);
  return fig.Write(path);
}

}  // namespace vlma::cli
