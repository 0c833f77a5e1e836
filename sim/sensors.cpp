#include "sim/sensors.h"

#include <algorithm>
#include <cmath>

#include "sim/random.h"

namespace vlma::sim {
namespace {

inline float GaussianFromHash(std::uint64_t h) {
  // Sum of 4 uniforms (Irwin-Hall), scaled to unit variance: cheap and good enough.
  float s = 0;
  for (int i = 0; i < 4; ++i) s += HashToUnit(Mix64(h + static_cast<std::uint64_t>(i)));
  return (s - 2.0f) * 1.7320508f;
}

}  // namespace

CameraRenderer::CameraRenderer(const CameraIntrinsics& intrinsics, CameraModelOptions options)
    : intrinsics_(intrinsics), options_(options) {
  const int w = intrinsics.width, h = intrinsics.height;
  rays_.resize(static_cast<size_t>(w) * h);
  pixel_angle_.resize(rays_.size());
  for (int v = 0; v < h; ++v) {
    for (int u = 0; u < w; ++u) {
      const Eigen::Vector3d r = intrinsics.Unproject(Eigen::Vector2d(u, v));
      const Eigen::Vector3d r1 = intrinsics.Unproject(Eigen::Vector2d(u + 1, v));
      const size_t i = static_cast<size_t>(v) * w + u;
      rays_[i] = r.cast<float>();
      pixel_angle_[i] = static_cast<float>(std::acos(std::clamp(r.dot(r1), -1.0, 1.0)));
    }
  }
}

Image CameraRenderer::Render(const Scene& scene, const Pose& T_asset_camera, float time_s,
                             float gain, std::uint64_t noise_seed, float* mean,
                             std::vector<std::int32_t>* ids) const {
  const int w = intrinsics_.width, h = intrinsics_.height;
  Image img;
  img.width = w;
  img.height = h;
  img.channels = 1;
  img.data.resize(static_cast<size_t>(w) * h);
  if (ids) ids->assign(img.data.size(), -1);
  const Eigen::Matrix3f R = T_asset_camera.linear().cast<float>();
  const Eigen::Vector3f origin = T_asset_camera.translation().cast<float>();
  const float cx = static_cast<float>(intrinsics_.cx), cy = static_cast<float>(intrinsics_.cy);
  const float inv_r2 = 1.0f / (cx * cx + cy * cy);
  const float sky_top = 0.95f * scene.lighting.ambient / 0.55f;
  // Tiles of coherent rays: cull the scene to the tile's frustum once, then test each
  // pixel against the few candidates (sorted by distance, early exit).
  constexpr int kTile = 8;
  const int tiles_x = (w + kTile - 1) / kTile, tiles_y = (h + kTile - 1) / kTile;
  double sum = 0;
#pragma omp parallel reduction(+ : sum)
  {
    std::vector<std::int32_t> cand;
    std::vector<float> near;
#pragma omp for schedule(dynamic, 8)
    for (int tile = 0; tile < tiles_x * tiles_y; ++tile) {
      const int u0 = (tile % tiles_x) * kTile, v0 = (tile / tiles_x) * kTile;
      const int u1 = std::min(u0 + kTile, w) - 1, v1 = std::min(v0 + kTile, h) - 1;
      // Corner rays of the tile, one pixel wider than the tile (distortion margin).
      auto corner = [&](int u, int v) {
        const int cu = std::clamp(u, 0, w - 1), cv = std::clamp(v, 0, h - 1);
        Eigen::Vector3f r = rays_[static_cast<size_t>(cv) * w + cu];
        // Push the corner outward by a pixel's angle to stay conservative.
        const float grow = 1.5f * pixel_angle_[static_cast<size_t>(cv) * w + cu];
        r += grow * Eigen::Vector3f(u < cx ? -1.0f : 1.0f, v < cy ? -1.0f : 1.0f, 0.0f);
        return Eigen::Vector3f(R * r);
      };
      const Eigen::Vector3f c00 = corner(u0 - 1, v0 - 1), c10 = corner(u1 + 1, v0 - 1);
      const Eigen::Vector3f c11 = corner(u1 + 1, v1 + 1), c01 = corner(u0 - 1, v1 + 1);
      Eigen::Vector3f normals[4] = {c00.cross(c10), c10.cross(c11), c11.cross(c01), c01.cross(c00)};
      const Eigen::Vector3f centre = c00 + c10 + c11 + c01;
      for (auto& n : normals) {
        if (n.dot(centre) < 0) n = -n;
      }
      scene.bvh.CollectFrustum(origin, normals, 4, &cand, &near);
      for (int v = v0; v <= v1; ++v) {
        std::uint8_t* row = img.row(v);
        for (int u = u0; u <= u1; ++u) {
          const size_t i = static_cast<size_t>(v) * w + u;
          Ray ray;
          ray.origin = origin;
          ray.dir = R * rays_[i];
          Hit hit;
          float radiance;
          if (scene.bvh.IntersectCandidates(ray, cand, near, &hit)) {
            scene.ApplyDamageGeometry(ray, &hit);
            const float cos_inc = std::max(std::abs(hit.normal.dot(ray.dir)), 0.15f);
            const float footprint = hit.t * pixel_angle_[i] / cos_inc;
            const Eigen::Vector3f p = ray.origin + hit.t * ray.dir;
            radiance = scene.AlbedoAt(hit, footprint, time_s) * scene.Irradiance(p, hit.normal);
            if (ids) (*ids)[i] = hit.primitive;
          } else {
            radiance = std::clamp(sky_top * (0.8f + 0.2f * ray.dir.z()), 0.0f, 1.2f);
          }
          sum += radiance;
          const float du = static_cast<float>(u) - cx, dv = static_cast<float>(v) - cy;
          const float vig = 1.0f - options_.vignetting * (du * du + dv * dv) * inv_r2;
          const float signal = 255.0f * std::min(1.0f, gain * radiance * vig);
          const std::uint64_t hn = Hash(noise_seed, i);
          const float shot = std::sqrt(std::max(signal, 0.0f)) * 0.12f;
          const float value = signal + (options_.noise_sigma + shot) * GaussianFromHash(hn);
          row[u] = static_cast<std::uint8_t>(std::clamp(std::lround(value), 0l, 255l));
        }
      }
    }
  }
  if (mean) *mean = static_cast<float>(sum / static_cast<double>(img.data.size()));
  return img;
}

float CameraRenderer::NextGain(float gain, float mean, float session_exposure) const {
  const float wanted = std::clamp(options_.target_mean / std::max(mean, 1e-3f), options_.min_gain,
                                  options_.max_gain) * session_exposure;
  return gain + 0.5f * (wanted - gain);
}

PointCloud ScanLidar(const Scene& scene, const Pose& T_asset_lidar, const LidarModel& m,
                     std::uint64_t seed, std::vector<std::int32_t>* ids) {
  const int n = m.beams * m.columns;
  std::vector<Eigen::Vector3f> pts(static_cast<size_t>(n));
  std::vector<float> inten(static_cast<size_t>(n));
  std::vector<std::int32_t> hit_ids(static_cast<size_t>(n), -2);  // -2 = no return
  const Eigen::Matrix3f R = T_asset_lidar.linear().cast<float>();
  const Eigen::Vector3f origin = T_asset_lidar.translation().cast<float>();
#pragma omp parallel for schedule(static)
  for (int c = 0; c < m.columns; ++c) {
    const double az = 2.0 * M_PI * c / m.columns;
    std::int32_t hint = -1;
    for (int b = 0; b < m.beams; ++b) {
      const double el = (m.fov_down_deg + (m.fov_up_deg - m.fov_down_deg) * b / std::max(1, m.beams - 1)) * M_PI / 180.0;
      const Eigen::Vector3f d_lidar(static_cast<float>(std::cos(el) * std::cos(az)),
                                    static_cast<float>(std::cos(el) * std::sin(az)),
                                    static_cast<float>(std::sin(el)));
      const size_t i = static_cast<size_t>(c) * m.beams + b;
      const std::uint64_t h = Hash(seed, i);
      if (m.dropout > 0 && HashToUnit(h) < m.dropout) continue;
      Ray ray;
      ray.origin = origin;
      ray.dir = R * d_lidar;
      ray.t_max = static_cast<float>(m.max_range);
      Hit hit;
      if (!scene.Cast(ray, &hit, hint)) continue;
      hint = hit.primitive;
      if (hit.t < m.min_range) continue;
      const Material mat = scene.MaterialOf(hit);
      if (AbsorbsLidar(mat)) continue;
      const float cos_inc = std::abs(hit.normal.dot(ray.dir));
      // Grazing returns are weak and often lost.
      if (cos_inc < 0.05f && HashToUnit(Mix64(h + 7)) < 0.7f) continue;
      const float range = hit.t + static_cast<float>(m.range_noise) * GaussianFromHash(Mix64(h + 11));
      const float fp = hit.t * static_cast<float>(m.beam_divergence) / std::max(cos_inc, 0.15f);
      const float albedo = scene.AlbedoAt(hit, std::max(fp, 0.02f), 0.0f);
      pts[i] = d_lidar * range;
      inten[i] = std::clamp(100.0f * albedo * LidarReflectivity(mat) * (0.3f + 0.7f * cos_inc) +
                                2.0f * GaussianFromHash(Mix64(h + 13)),
                            0.0f, 255.0f);
      hit_ids[i] = hit.primitive;
    }
  }
  PointCloud cloud;
  cloud.points.reserve(static_cast<size_t>(n));
  cloud.intensity.reserve(static_cast<size_t>(n));
  if (ids) ids->clear();
  for (size_t i = 0; i < hit_ids.size(); ++i) {
    if (hit_ids[i] == -2) continue;
    cloud.points.push_back(pts[i]);
    cloud.intensity.push_back(inten[i]);
    if (ids) ids->push_back(hit_ids[i]);
  }
  return cloud;
}

Pose DefaultLidarCamera() {
  const double pitch = 12.0 * M_PI / 180.0;
  const Eigen::Vector3d f(std::cos(pitch), 0, std::sin(pitch));  // optical axis, lidar frame
  const Eigen::Vector3d r(0, -1, 0);                             // image x (right)
  const Eigen::Vector3d d = f.cross(r);                          // image y (down)
  Pose T = Pose::Identity();
  T.linear().col(0) = r;
  T.linear().col(1) = d;
  T.linear().col(2) = f;
  T.translation() = Eigen::Vector3d(0.08, 0.0, -0.12);
  return T;
}

}  // namespace vlma::sim
