#include "client/change_outputs.h"

#include <json/json.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <fstream>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "align/changes/change_map_ply.h"
#include "align/changes/views.h"

namespace vlma::cli {
namespace {

using changes::Change;
using changes::ChangeKind;
using changes::ChangeReport;
using changes::CorePoint;

Json::Value Vec(const Eigen::Vector3d& v) {
  Json::Value a(Json::arrayValue);
  for (int k = 0; k < 3; ++k) a.append(std::round(v[k] * 1e4) / 1e4);
  return a;
}

double Round(double v, double q = 1e5) { return std::isfinite(v) ? std::round(v * q) / q : 0.0; }

Json::Value ChangeJson(const Change& c, const ChangeImages& img) {
  Json::Value j;
  j["id"] = c.id;
  j["kind"] = changes::ChangeKindName(c.kind);
  j["center"] = Vec(c.center);
  j["from_center"] = Vec(c.from_center);
  Json::Value box;
  box["min"] = Vec(c.box.min());
  box["max"] = Vec(c.box.max());
  j["bbox"] = box;
  j["area_m2"] = Round(c.area_m2);
  j["volume_m3"] = Round(c.volume_m3);
  j[c.kind == ChangeKind::kGain ? "max_height_m" : "max_depth_m"] = Round(c.max_magnitude_m);
  j["magnitude_m"] = Round(c.magnitude_m);
  j["mean_distance_m"] = Round(c.mean_distance_m);
  j["lod_m"] = Round(c.mean_lod_m);
  j["confidence"] = Round(c.confidence, 1e3);
  j["cores"] = c.cores;
  j["open_cores"] = c.open_cores;
  j["loss_cores"] = c.loss_cores;
  j["gain_cores"] = c.gain_cores;
  j["reference_time_ns"] = static_cast<Json::Int64>(c.reference_time);
  j["target_time_ns"] = static_cast<Json::Int64>(c.target_time);
  j["before_image"] = img.before;
  j["after_image"] = img.after;
  return j;
}


}  // namespace

Status WriteChangesJson(const std::filesystem::path& path, const ChangeReport& r, const std::string& reference,
                        const std::string& target, const std::string& frame, const std::vector<ChangeImages>& images) {
  Json::Value root;
  root["frame"] = frame;
  root["method"] = changes::ChangeMethodName(r.method);
  root["reference"] = reference;
  root["target"] = target;
  Json::Value s;
  s["reference_points"] = static_cast<Json::UInt64>(r.reference_points);
  s["target_points"] = static_cast<Json::UInt64>(r.target_points);
  s["reference_scans"] = static_cast<Json::UInt64>(r.reference_scans);
  s["target_scans"] = static_cast<Json::UInt64>(r.target_scans);
  s["paired_target_scans"] = static_cast<Json::UInt64>(r.paired_target_scans);
  s["candidate_cores"] = static_cast<Json::UInt64>(r.candidate_cores);
  s["measured_cores"] = static_cast<Json::UInt64>(r.measured_cores);
  s["open_loss_cores"] = static_cast<Json::UInt64>(r.open_loss_cores);
  s["open_gain_cores"] = static_cast<Json::UInt64>(r.open_gain_cores);
  s["unseen_cores"] = static_cast<Json::UInt64>(r.unseen_cores);
  s["obstructed_cores"] = static_cast<Json::UInt64>(r.obstructed_cores);
  s["sparse_cores"] = static_cast<Json::UInt64>(r.sparse_cores);
  s["median_lod_m"] = Round(r.median_lod_m);
  s["median_registration_sigma_m"] = Round(r.median_registration_sigma_m);
  s["total_ms"] = Round(r.total_ms, 10);
  root["summary"] = s;
  Json::Value stages(Json::arrayValue);
  for (const auto& st : r.stages) {
    Json::Value e;
    e["name"] = st.name;
    e["time_ms"] = Round(st.time_ms, 10);
    stages.append(e);
  }
  root["stages"] = stages;
  Json::Value list(Json::arrayValue);
  for (size_t i = 0; i < r.changes.size(); ++i) list.append(ChangeJson(r.changes[i], i < images.size() ? images[i] : ChangeImages{}));
  root["changes"] = list;
  Json::StreamWriterBuilder w;
  w["indentation"] = "  ";
  std::ofstream f(path);
  f << Json::writeString(w, root) << "\n";
  if (!f) return Internal("cannot write '" + path.string() + "'");
  return Status::Ok();
}

Status WriteChangeMapPly(const std::filesystem::path& path, const std::vector<CorePoint>& cores) {
  std::ofstream f(path, std::ios::binary);
  const std::string bytes = changes::ChangeMapPlyBytes(cores);
  f.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
  if (!f) return Internal("cannot write '" + path.string() + "'");
  return Status::Ok();
}

Status WriteChangesFigure(const std::filesystem::path& path, const ChangeReport& r, const std::string& caption) {
  Eigen::AlignedBox2f box;
  for (const auto& c : r.cores) box.extend(c.position.head<2>());
  if (box.isEmpty()) box.extend(Eigen::Vector2f(0, 0));
  box.extend(box.min() - Eigen::Vector2f(1, 1));
  box.extend(box.max() + Eigen::Vector2f(1, 1));
  const float span = std::max(box.sizes().x(), box.sizes().y());
  const int size = 1400;
  const float scale = static_cast<float>(size - 80) / std::max(span, 1.0f);
  const int w = static_cast<int>(box.sizes().x() * scale) + 80, h = static_cast<int>(box.sizes().y() * scale) + 110;
  cv::Mat img(h, w, CV_8UC3, cv::Scalar(255, 255, 255));
  const auto px = [&](const Eigen::Vector3d& p) {
    return cv::Point(static_cast<int>((p.x() - box.min().x()) * scale) + 40,
                     h - 70 - static_cast<int>((p.y() - box.min().y()) * scale));
  };
  // Insignificant first, significant on top (by magnitude).
  std::vector<size_t> order(r.cores.size());
  for (size_t i = 0; i < order.size(); ++i) order[i] = i;
  std::stable_sort(order.begin(), order.end(), [&](size_t a, size_t b) { return !r.cores[a].significant && r.cores[b].significant; });
  for (size_t i : order) {
    const CorePoint& c = r.cores[i];
    cv::Scalar colour(205, 205, 205);
    if (c.significant) {
      const bool gain = c.open ? c.from_target : c.distance > 0;
      const double m = c.open ? 1.0 : std::min(1.0, std::abs(static_cast<double>(c.distance)) / 0.2);
      const double k = 0.35 + 0.65 * m;
      colour = gain ? cv::Scalar(60 * (1 - k), 60 * (1 - k), 255 * k) : cv::Scalar(255 * k, 90 * (1 - k), 40 * (1 - k));
      if (c.open) colour *= 0.7;
    }
    cv::circle(img, px(c.position.cast<double>()), c.significant ? 2 : 1, colour, cv::FILLED);
  }
  for (const auto& c : r.changes) {
    const cv::Point p = px(c.center);
    const int radius = std::max(8, static_cast<int>(0.5 * c.box.sizes().head<2>().norm() * scale) + 4);
    cv::circle(img, p, radius, cv::Scalar(0, 0, 0), 1, cv::LINE_AA);
    if (c.kind == ChangeKind::kMoved) cv::arrowedLine(img, px(c.from_center), p, cv::Scalar(0, 140, 0), 1, cv::LINE_AA);
    cv::putText(img, std::to_string(c.id), p + cv::Point(radius, -radius), cv::FONT_HERSHEY_SIMPLEX, 0.45,
                cv::Scalar(0, 0, 0), 1, cv::LINE_AA);
  }
  cv::putText(img, caption, cv::Point(10, 24), cv::FONT_HERSHEY_SIMPLEX, 0.55, cv::Scalar(0, 0, 0), 1, cv::LINE_AA);
  const int y = h - 30;
  cv::circle(img, cv::Point(20, y), 5, cv::Scalar(255, 60, 20), cv::FILLED);
  cv::putText(img, "loss", cv::Point(30, y + 5), cv::FONT_HERSHEY_SIMPLEX, 0.45, cv::Scalar(0, 0, 0), 1, cv::LINE_AA);
  cv::circle(img, cv::Point(90, y), 5, cv::Scalar(20, 20, 255), cv::FILLED);
  cv::putText(img, "gain", cv::Point(100, y + 5), cv::FONT_HERSHEY_SIMPLEX, 0.45, cv::Scalar(0, 0, 0), 1, cv::LINE_AA);
  cv::circle(img, cv::Point(160, y), 5, cv::Scalar(205, 205, 205), cv::FILLED);
  cv::putText(img, "compared, not significant   (colour saturates at 0.2 m; darker = no opposite surface)",
              cv::Point(170, y + 5), cv::FONT_HERSHEY_SIMPLEX, 0.45, cv::Scalar(0, 0, 0), 1, cv::LINE_AA);
  const int bar = static_cast<int>(5.0f * scale);
  cv::line(img, cv::Point(w - 40 - bar, y), cv::Point(w - 40, y), cv::Scalar(0, 0, 0), 2);
  cv::putText(img, "5 m", cv::Point(w - 40 - bar, y - 8), cv::FONT_HERSHEY_SIMPLEX, 0.45, cv::Scalar(0, 0, 0), 1, cv::LINE_AA);
  if (!cv::imwrite(path.string(), img)) return Internal("cannot write '" + path.string() + "'");
  return Status::Ok();
}

std::vector<std::string> WriteChangeViews(const std::filesystem::path& dir, const ChangeReport& r, const Session& s,
                                          const Trajectory& T_frame_lidar, bool before) {
  std::vector<std::string> names(r.changes.size());
  if (!s.calibration || s.images.empty()) return names;
  std::vector<Pose> cams;
  std::vector<size_t> image_of;
  for (size_t i = 0; i < s.images.size(); ++i) {
    auto p = T_frame_lidar.At(s.images[i].stamp);
    if (!p.ok()) continue;
    cams.push_back(*p * s.calibration->T_lidar_camera);
    image_of.push_back(i);
  }
  for (size_t k = 0; k < r.changes.size(); ++k) {
    const Change& c = r.changes[k];
    const Eigen::Vector3d where = before ? c.from_center : c.center;
    const auto view = changes::BestView(where, cams, s.calibration->camera);
    if (!view) continue;
    auto image = s.LoadImage(image_of[view->index], false);
    if (!image.ok()) continue;
    const int type = image->channels == 3 ? CV_8UC3 : CV_8UC1;
    cv::Mat m(image->height, image->width, type, image->data.data());
    cv::Mat colour;
    if (image->channels == 1) cv::cvtColor(m, colour, cv::COLOR_GRAY2BGR);
    else colour = m.clone();
    const double f = s.calibration->camera.fx;
    const int radius = std::max(10, static_cast<int>(f * 0.5 * c.box.sizes().norm() / std::max(view->distance_m, 0.5)));
    const cv::Point p(static_cast<int>(view->pixel.x()), static_cast<int>(view->pixel.y()));
    cv::circle(colour, p, radius, before ? cv::Scalar(255, 160, 0) : cv::Scalar(0, 80, 255), 2, cv::LINE_AA);
    cv::putText(colour, std::string(before ? "before" : "after") + " #" + std::to_string(c.id), cv::Point(8, 22),
                cv::FONT_HERSHEY_SIMPLEX, 0.6, cv::Scalar(0, 255, 255), 2, cv::LINE_AA);
    const std::string name = "change_" + std::to_string(c.id) + (before ? "_before.jpg" : "_after.jpg");
    if (cv::imwrite((dir / name).string(), colour)) names[k] = name;
  }
  return names;
}

}  // namespace vlma::cli
