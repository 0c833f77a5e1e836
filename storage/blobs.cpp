#include "storage/blobs.h"

#include <cmath>
#include <string>

#include "storage/bytes.h"

namespace vlma {
namespace {

using storage_internal::ByteReader;
using storage_internal::ByteWriter;

constexpr size_t kPoseBytes = 56;
constexpr size_t kKeypointBytes = 24;

void WritePose(ByteWriter& w, const Pose& T) {
  Eigen::Quaterniond q(T.linear());
  q.normalize();
  if (q.w() < 0) q.coeffs() = -q.coeffs();
  for (double v : {T.translation().x(), T.translation().y(), T.translation().z(), q.x(), q.y(), q.z(), q.w()}) {
    w.F64(v);
  }
}

/// Reads 7 doubles; false when they are not a finite translation + unit quaternion.
bool ReadPose(ByteReader& r, Pose* T) {
  double v[7] = {0, 0, 0, 0, 0, 0, 0};
  for (double& x : v) x = r.F64();
  if (!r.ok()) return false;
  for (double x : v) {
    if (!std::isfinite(x)) return false;
  }
  const Eigen::Quaterniond q(v[6], v[3], v[4], v[5]);
  if (std::abs(q.norm() - 1.0) > 1e-6) return false;
  *T = Pose::Identity();
  T->linear() = q.normalized().toRotationMatrix();
  T->translation() = Eigen::Vector3d(v[0], v[1], v[2]);
  return true;
}

Status Corrupt(const char* kind, const std::string& what) {
  return DataLoss(std::string(kind) + " blob: " + what);
}

/// Common tail check: the reader consumed exactly the whole blob.
Status Finish(const ByteReader& r, const char* kind) {
  if (!r.ok()) return Corrupt(kind, "truncated");
  if (!r.at_end()) return Corrupt(kind, std::to_string(r.remaining()) + " unexpected trailing bytes");
  return Status::Ok();
}

/// Stamped poses (trajectory samples or spline knots) after a count.
Status ReadStampedPoses(ByteReader& r, const char* kind, std::vector<TimeNs>* stamps, std::vector<Pose>* poses) {
  const std::uint32_t n = r.U32();
  if (!r.CanHold(n, 8 + kPoseBytes)) return Corrupt(kind, "truncated (declares " + std::to_string(n) + " poses)");
  stamps->resize(n);
  poses->resize(n, Pose::Identity());
  for (std::uint32_t i = 0; i < n; ++i) {
    (*stamps)[i] = r.I64();
    if (!ReadPose(r, &(*poses)[i])) return Corrupt(kind, "pose " + std::to_string(i) + " is not a rigid transform");
    if (i > 0 && (*stamps)[i] <= (*stamps)[i - 1]) {
      return Corrupt(kind, "stamp " + std::to_string(i) + " does not increase");
    }
  }
  return Status::Ok();
}

void WriteStampedPoses(ByteWriter& w, const std::vector<TimeNs>& stamps, const std::vector<Pose>& poses) {
  w.U32(static_cast<std::uint32_t>(stamps.size()));
  for (size_t i = 0; i < stamps.size(); ++i) {
    w.I64(stamps[i]);
    WritePose(w, poses[i]);
  }
}

}  // namespace

Blob EncodePose(const Pose& T) {
  ByteWriter w(kPoseBytes);
  WritePose(w, T);
  return w.Take();
}

Result<Pose> DecodePose(BlobView bytes) {
  ByteReader r(bytes);
  Pose T = Pose::Identity();
  if (!ReadPose(r, &T)) return Corrupt("pose", r.ok() ? "not a rigid transform" : "truncated");
  VLMA_RETURN_IF_ERROR(Finish(r, "pose"));
  return T;
}

Blob EncodeTrajectory(const Trajectory& trajectory) {
  ByteWriter w(8 + trajectory.size() * (8 + kPoseBytes));
  w.Magic("VTJ1");
  WriteStampedPoses(w, trajectory.stamps, trajectory.poses);
  return w.Take();
}

Result<Trajectory> DecodeTrajectory(BlobView bytes) {
  ByteReader r(bytes);
  if (!r.Magic("VTJ1")) return Corrupt("trajectory", "bad magic");
  Trajectory t;
  VLMA_RETURN_IF_ERROR(ReadStampedPoses(r, "trajectory", &t.stamps, &t.poses));
  VLMA_RETURN_IF_ERROR(Finish(r, "trajectory"));
  return t;
}

Blob EncodeFeatures(const Features& features) {
  ByteWriter w(8 + features.size() * (kKeypointBytes + 32));
  w.Magic("VFT1");
  w.U32(static_cast<std::uint32_t>(features.size()));
  for (const Keypoint& k : features.keypoints) {
    for (float v : {k.x, k.y, k.size, k.angle, k.response}) w.F32(v);
    w.I32(k.octave);
  }
  for (const Descriptor& d : features.descriptors) w.Raw(d);
  return w.Take();
}

Result<Features> DecodeFeatures(BlobView bytes) {
  ByteReader r(bytes);
  if (!r.Magic("VFT1")) return Corrupt("features", "bad magic");
  const std::uint32_t n = r.U32();
  if (!r.CanHold(n, kKeypointBytes + 32)) return Corrupt("features", "truncated");
  Features f;
  f.keypoints.resize(n);
  f.descriptors.resize(n);
  for (Keypoint& k : f.keypoints) {
    k.x = r.F32();
    k.y = r.F32();
    k.size = r.F32();
    k.angle = r.F32();
    k.response = r.F32();
    k.octave = r.I32();
  }
  for (Descriptor& d : f.descriptors) {
    const BlobView raw = r.Raw(d.size());
    if (!r.ok()) break;
    std::copy(raw.begin(), raw.end(), d.begin());
  }
  VLMA_RETURN_IF_ERROR(Finish(r, "features"));
  return f;
}

Blob EncodeBow(const BowVector& bow) {
  ByteWriter w(8 + bow.size() * 12);
  w.Magic("VBW1");
  w.U32(static_cast<std::uint32_t>(bow.size()));
  for (const auto& [word, weight] : bow) {
    w.U32(word);
    w.F64(weight);
  }
  return w.Take();
}

Result<BowVector> DecodeBow(BlobView bytes) {
  ByteReader r(bytes);
  if (!r.Magic("VBW1")) return Corrupt("BoW", "bad magic");
  const std::uint32_t n = r.U32();
  if (!r.CanHold(n, 12)) return Corrupt("BoW", "truncated");
  BowVector bow(n);
  for (auto& [word, weight] : bow) {
    word = r.U32();
    weight = r.F64();
  }
  VLMA_RETURN_IF_ERROR(Finish(r, "BoW"));
  return bow;
}

Blob EncodeMatrix(const Eigen::MatrixXf& matrix) {
  ByteWriter w(static_cast<size_t>(matrix.size()) * 4);
  for (Eigen::Index i = 0; i < matrix.size(); ++i) w.F32(matrix.data()[i]);
  return w.Take();
}

Result<Eigen::MatrixXf> DecodeMatrix(BlobView bytes, std::int64_t rows, std::int64_t cols) {
  if (rows < 0 || cols < 0 || rows > (1 << 20) || cols > (1 << 20) ||
      static_cast<std::uint64_t>(rows) * static_cast<std::uint64_t>(cols) * 4 != bytes.size()) {
    return Corrupt("matrix", std::to_string(rows) + "x" + std::to_string(cols) + " floats do not match " +
                                 std::to_string(bytes.size()) + " bytes");
  }
  Eigen::MatrixXf m = Eigen::MatrixXf::Zero(rows, cols);
  ByteReader r(bytes);
  for (Eigen::Index i = 0; i < m.size(); ++i) m.data()[i] = r.F32();
  VLMA_RETURN_IF_ERROR(Finish(r, "matrix"));
  return m;
}

Blob EncodeCalibration(const Calibration& calibration) {
  const CameraIntrinsics& c = calibration.camera;
  ByteWriter w(160 + calibration.camera_name.size());
  w.Magic("VCL1");
  w.String(calibration.camera_name);
  w.U8(static_cast<std::uint8_t>(c.model));
  w.I32(c.width);
  w.I32(c.height);
  for (double v : {c.fx, c.fy, c.cx, c.cy}) w.F64(v);
  for (double v : c.distortion) w.F64(v);
  WritePose(w, calibration.T_lidar_camera);
  return w.Take();
}

Result<Calibration> DecodeCalibration(BlobView bytes) {
  ByteReader r(bytes);
  if (!r.Magic("VCL1")) return Corrupt("calibration", "bad magic");
  Calibration cal;
  cal.camera_name = r.String();
  const std::uint8_t model = r.U8();
  if (model > static_cast<std::uint8_t>(CameraModel::kFisheye)) {
    return Corrupt("calibration", "unknown camera model " + std::to_string(model));
  }
  CameraIntrinsics& c = cal.camera;
  c.model = static_cast<CameraModel>(model);
  c.width = r.I32();
  c.height = r.I32();
  c.fx = r.F64();
  c.fy = r.F64();
  c.cx = r.F64();
  c.cy = r.F64();
  for (double& d : c.distortion) d = r.F64();
  if (!ReadPose(r, &cal.T_lidar_camera)) return Corrupt("calibration", "bad T_lidar_camera or truncated");
  VLMA_RETURN_IF_ERROR(Finish(r, "calibration"));
  return cal;
}

Blob EncodeSplineParameters(const SE3SplineParameters& parameters) {
  ByteWriter w(24 + parameters.knot_times.size() * (8 + kPoseBytes));
  w.Magic("VSP1");
  w.I64(parameters.valid_begin);
  w.I64(parameters.valid_end);
  WriteStampedPoses(w, parameters.knot_times, parameters.control_poses);
  return w.Take();
}

Result<SE3SplineParameters> DecodeSplineParameters(BlobView bytes) {
  ByteReader r(bytes);
  if (!r.Magic("VSP1")) return Corrupt("spline", "bad magic");
  SE3SplineParameters p;
  p.valid_begin = r.I64();
  p.valid_end = r.I64();
  VLMA_RETURN_IF_ERROR(ReadStampedPoses(r, "spline", &p.knot_times, &p.control_poses));
  VLMA_RETURN_IF_ERROR(Finish(r, "spline"));
  return p;
}

Blob EncodePoseSupport(std::span<const PoseSupport> support) {
  ByteWriter w(8 + support.size() * 9);
  w.Magic("VPS1");
  w.U32(static_cast<std::uint32_t>(support.size()));
  for (const PoseSupport& s : support) {
    w.U8(static_cast<std::uint8_t>(s.status));
    w.F32(static_cast<float>(s.gap_s));
    w.F32(static_cast<float>(s.sigma_m));
  }
  return w.Take();
}

Result<std::vector<PoseSupport>> DecodePoseSupport(BlobView bytes) {
  ByteReader r(bytes);
  if (!r.Magic("VPS1")) return Corrupt("pose support", "bad magic");
  const std::uint32_t n = r.U32();
  if (!r.CanHold(n, 9)) return Corrupt("pose support", "truncated (declares " + std::to_string(n) + " poses)");
  std::vector<PoseSupport> out(n);
  for (PoseSupport& s : out) {
    const std::uint8_t status = r.U8();
    s.gap_s = r.F32();
    s.sigma_m = r.F32();
    if (status > static_cast<std::uint8_t>(SupportStatus::kUnsupported)) {
      return Corrupt("pose support", "unknown status " + std::to_string(status));
    }
    if (std::isnan(s.gap_s) || s.gap_s < 0) return Corrupt("pose support", "gap must be >= 0");
    s.status = static_cast<SupportStatus>(status);
  }
  VLMA_RETURN_IF_ERROR(Finish(r, "pose support"));
  return out;
}

Blob EncodePoseCovariances(std::span<const Eigen::Matrix<double, 6, 6>> covariance) {
  ByteWriter w(8 + covariance.size() * 21 * 4);
  w.Magic("VPC1");
  w.U32(static_cast<std::uint32_t>(covariance.size()));
  for (const auto& c : covariance) {
    for (int i = 0; i < 6; ++i) {
      for (int j = i; j < 6; ++j) w.F32(static_cast<float>(0.5 * (c(i, j) + c(j, i))));
    }
  }
  return w.Take();
}

Result<std::vector<Eigen::Matrix<double, 6, 6>>> DecodePoseCovariances(BlobView bytes) {
  ByteReader r(bytes);
  if (!r.Magic("VPC1")) return Corrupt("pose covariance", "bad magic");
  const std::uint32_t n = r.U32();
  if (!r.CanHold(n, 21 * 4)) return Corrupt("pose covariance", "truncated (declares " + std::to_string(n) + " poses)");
  std::vector<Eigen::Matrix<double, 6, 6>> out(n);
  for (size_t k = 0; k < out.size(); ++k) {
    auto& c = out[k];
    for (int i = 0; i < 6; ++i) {
      for (int j = i; j < 6; ++j) c(i, j) = c(j, i) = r.F32();
    }
    if (!c.allFinite() || (c.diagonal().array() < 0).any()) {
      return Corrupt("pose covariance", "pose " + std::to_string(k) + " has a non-finite entry or a negative variance");
    }
  }
  VLMA_RETURN_IF_ERROR(Finish(r, "pose covariance"));
  return out;
}

}  // namespace vlma
