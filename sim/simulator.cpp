#include "sim/simulator.h"

#include <chrono>
#include <cmath>
#include <fstream>
#include <iomanip>
#include <sstream>

#include "core/se3.h"
#include "io/calibration.h"
#include "io/image.h"
#include "io/pointcloud.h"
#include "io/session.h"
#include "io/trajectory.h"
#include "sim/random.h"

namespace vlma::sim {
namespace {

namespace fs = std::filesystem;

constexpr TimeNs kEpoch = 1'700'000'000'000'000'000;  // 2023-11-14, arbitrary
constexpr TimeNs kDayNs = 86'400'000'000'000;

std::string Json(double v) {
  std::ostringstream s;
  s << std::setprecision(10) << v;
  return s.str();
}
std::string Json(const std::string& v) { return "\"" + v + "\""; }
std::string JsonVec(const Eigen::Vector3f& v) {
  std::ostringstream s;
  s << std::setprecision(7) << "[" << v.x() << ", " << v.y() << ", " << v.z() << "]";
  return s.str();
}
std::string JsonBox(const Eigen::AlignedBox3f& b) {
  if (b.isEmpty()) return "null";
  return "{\"min\": " + JsonVec(b.min()) + ", \"max\": " + JsonVec(b.max()) + "}";
}
const char* ObjectChangeName(ObjectChange::Kind k) {
  switch (k) {
    case ObjectChange::Kind::kMoved: return "moved";
    case ObjectChange::Kind::kRemoved: return "removed";
    case ObjectChange::Kind::kAdded: return "added";
  }
  return "?";
}
/// Per-session truth: objects that differ from session 0 and every damage patch present.
std::string JsonTruth(const SessionSummary& s) {
  std::ostringstream j;
  j << ",\n     \"changes\": [";
  for (size_t i = 0; i < s.object_changes.size(); ++i) {
    const ObjectChange& c = s.object_changes[i];
    j << (i ? ",\n       " : "\n       ") << "{\"id\": " << Json(c.id) << ", \"kind\": " << Json(ObjectChangeName(c.kind))
      << ", \"object\": " << Json(c.type) << ", \"before\": " << JsonBox(c.before) << ", \"after\": " << JsonBox(c.after)
      << "}";
  }
  j << "],\n     \"damage\": [";
  for (size_t i = 0; i < s.damage.size(); ++i) {
    const DamageTruth& d = s.damage[i];
    j << (i ? ",\n       " : "\n       ") << "{\"kind\": " << Json(d.kind) << ", \"center\": " << JsonVec(d.center)
      << ", \"normal\": " << JsonVec(d.normal) << ", \"radius\": " << Json(d.radius) << ", \"depth\": " << Json(d.depth)
      << ", \"height\": " << Json(d.height) << ", \"session\": " << d.session << ", \"grew\": " << (d.grew ? "true" : "false")
      << ", \"growing\": " << (d.growing ? "true" : "false") << ", \"texture_only\": " << (d.texture_only ? "true" : "false")
      << "}";
  }
  j << "]";
  return j.str();
}

std::string JsonPose(const Pose& T) {
  std::ostringstream s;
  s << std::setprecision(12) << "[";
  for (int r = 0; r < 4; ++r) {
    s << (r ? ", " : "") << "[";
    for (int c = 0; c < 4; ++c) s << (c ? ", " : "") << T.matrix()(r, c);
    s << "]";
  }
  return s.str() + "]";
}

const char* TextureName(TextureLevel t) {
  switch (t) {
    case TextureLevel::kNormal: return "normal";
    case TextureLevel::kLow: return "low";
    case TextureLevel::kNone: return "none";
  }
  return "?";
}

Status WriteScenario(const SimOptions& o, const std::vector<SessionSummary>& sessions) {
  std::ostringstream j;
  j << "{\n  \"generator\": \"vlma-sim\",\n";
  j << "  \"scene\": " << Json(SceneKindName(o.scene)) << ",\n";
  j << "  \"seed\": " << o.seed << ",\n  \"sessions\": " << o.sessions << ",\n";
  j << "  \"duration_s\": " << Json(o.duration) << ",\n  \"speed_mps\": " << Json(o.speed) << ",\n";
  j << "  \"routes\": [";
  for (size_t i = 0; i < o.routes.size(); ++i) j << (i ? ", " : "") << Json(RouteModeName(o.routes[i]));
  j << "],\n  \"drift_percent\": " << Json(o.drift_percent) << ",\n";
  j << "  \"offset_m\": [" << Json(o.offset_min) << ", " << Json(o.offset_max) << "],\n";
  j << "  \"changes\": " << Json(ChangeLevelName(o.changes)) << ",\n";
  j << "  \"growing_spall_m\": " << Json(o.growing_spall_m) << ",\n";
  j << "  \"truth\": \"per session, asset frame: 'changes' = objects that differ from session 0 (bounding boxes "
       "before = in session 0, after = in this session), 'damage' = every damage patch present (cumulative; "
       "spall depth below the intact surface, debris height above the ground, the session that introduced it)\",\n";
  j << "  \"texture\": " << Json(TextureName(o.texture)) << ",\n";
  j << "  \"lidar_dropout\": " << Json(o.lidar_dropout) << ",\n  \"darkness\": " << Json(o.darkness) << ",\n";
  j << "  \"foreign\": " << (o.foreign ? "true" : "false") << ",\n  \"chain\": " << (o.chain ? "true" : "false") << ",\n";
  j << "  \"camera\": {\"width\": " << o.width << ", \"height\": " << o.height << ", \"focal_px\": " << Json(o.focal)
    << ", \"distortion\": " << (o.distortion ? "true" : "false") << ", \"rate_hz\": " << Json(o.camera_rate)
    << ", \"format\": " << Json(o.image_format) << ", \"enabled\": " << (o.write_images ? "true" : "false") << "},\n";
  j << "  \"lidar\": {\"model\": \"VLP-16\", \"beams\": 16, \"fov_deg\": [-15, 15], \"azimuth_step_deg\": 0.2, "
       "\"rate_hz\": " << Json(o.lidar_rate) << ", \"range_noise_m\": 0.02, \"max_range_m\": 100, \"format\": "
    << Json(o.scan_format) << "},\n";
  j << "  \"T_lidar_camera\": " << JsonPose(DefaultLidarCamera()) << ",\n";
  j << "  \"session_list\": [\n";
  for (size_t i = 0; i < sessions.size(); ++i) {
    const auto& s = sessions[i];
    j << "    {\"index\": " << s.index << ", \"dir\": " << Json(s.dir.filename().string())
      << ", \"route\": " << Json(RouteModeName(s.route)) << ", \"foreign\": " << (s.foreign ? "true" : "false")
      << ", \"chain_window\": " << s.chain_window << ", \"scans\": " << s.scans << ", \"images\": " << s.images
      << ", \"duration_s\": " << Json(s.duration) << ", \"path_length_m\": " << Json(s.path_length)
      << ", \"drift_max_error_m\": " << Json(s.drift_max_error) << ", \"changed_objects\": " << s.changed_objects
      << ", \"damage_patches\": " << s.damage_patches << ", \"mean_points_per_scan\": " << Json(s.mean_points_per_scan)
      << ",\n     \"T_world_asset\": " << JsonPose(s.T_world_asset) << JsonTruth(s) << "}"
      << (i + 1 < sessions.size() ? "," : "") << "\n";
  }
  j << "  ]\n}\n";
  std::ofstream f(o.out / "scenario.json");
  f << j.str();
  if (!f) return Internal("cannot write " + (o.out / "scenario.json").string());
  return Status::Ok();
}

std::string StampName(TimeNs t, const std::string& ext) { return std::to_string(t) + "." + ext; }

Result<SessionSummary> SimulateSession(const SimOptions& o, int index, const SimProgress& progress) {
  const auto t_start = std::chrono::steady_clock::now();
  SessionSummary sum;
  sum.index = index;
  sum.foreign = o.foreign && index == o.sessions - 1 && o.sessions > 1;
  sum.route = index == 0 ? RouteMode::kSame : o.routes[std::min<size_t>(static_cast<size_t>(index), o.routes.size() - 1)];
  if (o.chain) {
    sum.route = RouteMode::kSame;
    sum.chain_window = index;
  }
  sum.dir = o.out / ("session_" + std::to_string(index));
  std::error_code ec;
  fs::create_directories(sum.dir / "scans", ec);
  if (o.write_images) fs::create_directories(sum.dir / "images", ec);
  if (ec) return Internal("cannot create " + sum.dir.string() + ": " + ec.message());

  SceneOptions so;
  so.kind = o.scene;
  so.seed = sum.foreign ? Hash(o.seed, 0xF0E1u) : o.seed;
  so.route_length = o.speed * o.duration;
  so.sessions = o.sessions;
  so.chain = o.chain;
  so.texture = o.texture;
  so.darkness = o.darkness;
  so.changes = o.changes;
  so.growing_spall_m = o.growing_spall_m;
  so.session = sum.foreign ? 0 : index;
  const Scene scene = BuildScene(so);
  sum.changed_objects = scene.num_changed;
  sum.damage_patches = scene.damage.size();
  sum.object_changes = scene.object_changes;
  sum.damage = scene.damage_truth;

  MotionOptions mo;
  mo.speed = o.speed;
  mo.duration = o.duration;
  mo.mode = sum.route;
  mo.chain_index = sum.chain_window;
  mo.seed = Hash(o.seed, static_cast<std::uint64_t>(index), 0x3077u);
  const GroundTruthMotion motion(scene, mo);
  sum.duration = motion.duration();

  // Sensor clocks: lidar at lidar_rate from the session start, camera offset by 37 ms.
  const TimeNs t0 = kEpoch + index * 30 * kDayNs + static_cast<TimeNs>(Hash(o.seed, index) % 1000) * 1'000'000'000;
  const auto lidar_dt = static_cast<TimeNs>(std::llround(1e9 / o.lidar_rate));
  const auto cam_dt = static_cast<TimeNs>(std::llround(1e9 / o.camera_rate));
  std::vector<TimeNs> scan_t;
  for (TimeNs t = 0; ToSeconds(t) <= sum.duration + 1e-9; t += lidar_dt) scan_t.push_back(t);
  std::vector<TimeNs> image_t;
  if (o.write_images) {
    for (TimeNs t = 37'000'000; t < scan_t.back(); t += cam_dt) image_t.push_back(t);
  }
  // Ground truth at every sensor time; estimate (SLAM output) at scan times.
  std::vector<Pose> gt_scan(scan_t.size());
  for (size_t k = 0; k < scan_t.size(); ++k) gt_scan[k] = motion.At(ToSeconds(scan_t[k]));
  DriftOptions dopt;
  dopt.percent = o.drift_percent;
  dopt.offset_min = o.offset_min;
  dopt.offset_max = o.offset_max;
  dopt.seed = Hash(o.seed, static_cast<std::uint64_t>(index), 0xD21u);
  const DriftResult drift = ApplyDrift(gt_scan, dopt);
  sum.path_length = drift.path_length;
  sum.drift_max_error = drift.max_error;
  sum.T_world_asset = drift.T_world_asset;

  Trajectory est, gt;
  for (size_t k = 0; k < scan_t.size(); ++k) {
    est.stamps.push_back(t0 + scan_t[k]);
    est.poses.push_back(drift.T_world_lidar[k]);
  }
  {
    std::vector<std::pair<TimeNs, Pose>> all;
    for (size_t k = 0; k < scan_t.size(); ++k) all.emplace_back(scan_t[k], gt_scan[k]);
    for (TimeNs t : image_t) all.emplace_back(t, motion.At(ToSeconds(t)));
    std::sort(all.begin(), all.end(), [](const auto& a, const auto& b) { return a.first < b.first; });
    for (const auto& [t, T] : all) {
      gt.stamps.push_back(t0 + t);
      gt.poses.push_back(T);
    }
  }
  VLMA_RETURN_IF_ERROR(WriteTum(sum.dir / "trajectory.tum", est));
  VLMA_RETURN_IF_ERROR(WriteTum(sum.dir / "ground_truth.tum", gt));

  Calibration calib;
  calib.camera = o.Intrinsics();
  calib.T_lidar_camera = DefaultLidarCamera();
  if (o.write_images) VLMA_RETURN_IF_ERROR(WriteCalibration(sum.dir / "calibration.yaml", calib));
  SessionMetadata meta;
  meta.asset = std::string(SceneKindName(o.scene)) + "-" + std::to_string(so.seed);
  {
    const std::time_t secs = static_cast<std::time_t>((t0) / 1'000'000'000);
    std::tm tm{};
    gmtime_r(&secs, &tm);
    char buf[16];
    std::strftime(buf, sizeof buf, "%Y-%m-%d", &tm);
    meta.capture_date = buf;
  }
  meta.camera = o.write_images ? "sim-camera" : "";
  meta.lidar = "sim-VLP-16";
  meta.extra["simulator"] = "vlma-sim";
  meta.extra["route"] = RouteModeName(sum.route);
  VLMA_RETURN_IF_ERROR(WriteMetadata(sum.dir / "metadata.yaml", meta));

  LidarModel lidar;
  lidar.dropout = o.lidar_dropout;
  const size_t total = scan_t.size() + image_t.size();
  size_t done = 0, points = 0;
  for (size_t k = 0; k < scan_t.size(); ++k) {
    const PointCloud cloud = ScanLidar(scene, gt_scan[k], lidar, Hash(o.seed, index, static_cast<std::uint64_t>(k)));
    points += cloud.size();
    VLMA_RETURN_IF_ERROR(WritePointCloud(sum.dir / "scans" / StampName(t0 + scan_t[k], o.scan_format), cloud));
    if (progress && (++done % 10 == 0)) progress(index, static_cast<double>(done) / static_cast<double>(total));
  }
  sum.scans = scan_t.size();
  sum.mean_points_per_scan = static_cast<double>(points) / std::max<size_t>(1, scan_t.size());
  if (o.write_images) {
    const CameraRenderer camera(calib.camera);
    float gain = scene.lighting.exposure * 1.2f;
    for (size_t k = 0; k < image_t.size(); ++k) {
      const double ts = ToSeconds(image_t[k]);
      const Pose T_asset_camera = motion.At(ts) * calib.T_lidar_camera;
      float mean = 0;
      const Image img = camera.Render(scene, T_asset_camera, static_cast<float>(ts), gain,
                                      Hash(o.seed, index, 0x1000000u + k), &mean);
      gain = camera.NextGain(gain, mean, scene.lighting.exposure);
      VLMA_RETURN_IF_ERROR(WriteImage(sum.dir / "images" / StampName(t0 + image_t[k], o.image_format), img, 92));
      if (progress && (++done % 10 == 0)) progress(index, static_cast<double>(done) / static_cast<double>(total));
    }
    sum.images = image_t.size();
  }
  if (progress) progress(index, 1.0);
  sum.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t_start).count();
  return sum;
}

}  // namespace

Status SimOptions::Validate() const {
  if (sessions < 1 || sessions > 100) return InvalidArgument("--sessions must be in [1, 100]");
  if (out.empty()) return InvalidArgument("--out is required");
  if (!(duration >= 2.0 && duration <= 3600.0)) return InvalidArgument("--duration must be in [2, 3600] s");
  if (!(speed >= 0.3 && speed <= 5.0)) return InvalidArgument("--speed must be in [0.3, 5] m/s");
  if (routes.empty()) return InvalidArgument("--route needs at least one mode");
  if (!(drift_percent >= 0 && drift_percent <= 20)) return InvalidArgument("--drift must be in [0, 20] percent");
  if (!(offset_min >= 0 && offset_max >= offset_min && offset_max <= 1e5)) {
    return InvalidArgument("--offset must be MIN-MAX metres with 0 <= MIN <= MAX");
  }
  if (!(growing_spall_m >= 0 && growing_spall_m <= 0.05)) return InvalidArgument("--growing-spall must be in [0, 0.05] m");
  if (!(lidar_dropout >= 0 && lidar_dropout < 1)) return InvalidArgument("--lidar-dropout must be in [0, 1)");
  if (!(darkness >= 0 && darkness <= 0.95)) return InvalidArgument("--darkness must be in [0, 0.95]");
  if (width < 64 || height < 48 || width > 4096 || height > 4096) return InvalidArgument("image size out of range");
  if (!(focal > 10)) return InvalidArgument("--focal must be > 10 px");
  if (!(camera_rate >= 1 && camera_rate <= 60)) return InvalidArgument("--camera-rate must be in [1, 60] Hz");
  if (!(lidar_rate >= 1 && lidar_rate <= 20)) return InvalidArgument("--lidar-rate must be in [1, 20] Hz");
  if (image_format != "jpg" && image_format != "png") return InvalidArgument("--image-format must be jpg or png");
  if (scan_format != "bin" && scan_format != "pcd" && scan_format != "ply") {
    return InvalidArgument("--scan-format must be bin, pcd or ply");
  }
  if (foreign && sessions < 2) return InvalidArgument("--foreign needs at least 2 sessions");
  if (chain && sessions < 2) return InvalidArgument("--chain needs at least 2 sessions");
  return Status::Ok();
}

CameraIntrinsics SimOptions::Intrinsics() const {
  CameraIntrinsics k;
  k.model = CameraModel::kPinhole;
  k.width = width;
  k.height = height;
  k.fx = k.fy = focal;
  k.cx = 0.5 * width - 0.5;
  k.cy = 0.5 * height - 0.5;
  if (distortion) k.distortion = {-0.28, 0.07, 2e-4, -1.5e-4, 0.0};
  return k;
}

Result<std::vector<RouteMode>> ParseRoutes(const std::string& text) {
  std::vector<RouteMode> out;
  std::stringstream ss(text);
  std::string word;
  while (std::getline(ss, word, ',')) {
    if (word == "same") out.push_back(RouteMode::kSame);
    else if (word == "reverse") out.push_back(RouteMode::kReverse);
    else if (word == "shifted") out.push_back(RouteMode::kShifted);
    else if (word == "partial") out.push_back(RouteMode::kPartial);
    else return InvalidArgument("unknown route mode '" + word + "' (same|reverse|shifted|partial)");
  }
  if (out.empty()) return InvalidArgument("empty --route");
  return out;
}

Result<std::vector<SessionSummary>> Simulate(const SimOptions& o, const SimProgress& progress) {
  VLMA_RETURN_IF_ERROR(o.Validate());
  std::error_code ec;
  fs::create_directories(o.out, ec);
  if (ec) return Internal("cannot create " + o.out.string() + ": " + ec.message());
  std::vector<SessionSummary> sessions;
  for (int i = 0; i < o.sessions; ++i) {
    auto s = SimulateSession(o, i, progress);
    if (!s.ok()) return s.status();
    sessions.push_back(std::move(s).value());
  }
  VLMA_RETURN_IF_ERROR(WriteScenario(o, sessions));
  return sessions;
}

}  // namespace vlma::sim
