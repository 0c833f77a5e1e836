#pragma once
/// Binary forms of the value types the archive stores as blobs (little endian; each starts
/// with a 4-byte magic naming its kind and version, e.g. "VTJ1").
///
/// Poses are 7 doubles tx ty tz qx qy qz qw (metres; unit quaternion with qw >= 0): the
/// translation round-trips bit-exactly, the rotation matrix to ~1e-15 (quaternion
/// conversion). Timestamps are int64 ns and round-trip exactly.
/// Decoders return DATA_LOSS naming the blob kind for truncation, a wrong magic, trailing
/// bytes or invalid content (non-unit quaternion, non-increasing stamps); they never crash.
/// Encoders expect valid input (the archive validates before encoding).
/// All functions are pure and thread-safe.

#include <cstdint>
#include <span>
#include <vector>

#include <Eigen/Core>

#include "align/features.h"
#include "align/spline.h"
#include "align/support.h"
#include "align/vocabulary.h"
#include "core/status.h"
#include "core/types.h"
#include "io/calibration.h"
#include "io/trajectory.h"

namespace vlma {

using Blob = std::vector<std::uint8_t>;
using BlobView = std::span<const std::uint8_t>;

/// 56 bytes, no magic (used inside other blobs and for single-pose columns).
Blob EncodePose(const Pose& T);
Result<Pose> DecodePose(BlobView bytes);

/// "VTJ1" | u32 n | n x (i64 stamp, 7 f64 pose): 8 + 64 n bytes.
Blob EncodeTrajectory(const Trajectory& trajectory);
Result<Trajectory> DecodeTrajectory(BlobView bytes);

/// "VFT1" | u32 n | n x (f32 x, y, size, angle, response, i32 octave) | n x 32 descriptor bytes.
Blob EncodeFeatures(const Features& features);
Result<Features> DecodeFeatures(BlobView bytes);

/// "VBW1" | u32 n | n x (u32 word, f64 weight).
Blob EncodeBow(const BowVector& bow);
Result<BowVector> DecodeBow(BlobView bytes);

/// rows x cols float32, column-major, no header (the shape is stored next to it).
Blob EncodeMatrix(const Eigen::MatrixXf& matrix);
Result<Eigen::MatrixXf> DecodeMatrix(BlobView bytes, std::int64_t rows, std::int64_t cols);

/// "VCL1" | camera name | model | width, height | fx fy cx cy | 5 distortion | T_lidar_camera.
Blob EncodeCalibration(const Calibration& calibration);
Result<Calibration> DecodeCalibration(BlobView bytes);

/// "VPS1" | u32 n | n x (u8 status, f32 gap_s (inf: no relative pose), f32 sigma_m (NaN: unknown)).
/// gap_s and sigma_m round-trip at float precision.
Blob EncodePoseSupport(std::span<const PoseSupport> support);
Result<std::vector<PoseSupport>> DecodePoseSupport(BlobView bytes);

/// "VPC1" | u32 n | n x 21 f32 (the upper triangle of a symmetric 6x6 covariance, row-major:
/// c00 c01 .. c05 c11 .. c55, as io/covariance.h). Float precision (~7 digits) is ample for
/// uncertainties. DATA_LOSS for a non-finite entry or a negative diagonal.
Blob EncodePoseCovariances(std::span<const Eigen::Matrix<double, 6, 6>> covariance);
Result<std::vector<Eigen::Matrix<double, 6, 6>>> DecodePoseCovariances(BlobView bytes);

/// "VSP1" | i64 valid_begin, valid_end | u32 n | n x (i64 knot time, 7 f64 control pose).
Blob EncodeSplineParameters(const SE3SplineParameters& parameters);
Result<SE3SplineParameters> DecodeSplineParameters(BlobView bytes);

}  // namespace vlma
