#pragma once
/// Basic value types shared by every module.
/// Time is integer nanoseconds (exact; TUM's decimal seconds are parsed digit by digit).
/// Poses are rigid transforms named by frames: T_a_b maps points in frame b into frame a.

#include <cstdint>

#include <Eigen/Core>
#include <Eigen/Geometry>

namespace vlma {

using TimeNs = std::int64_t;  ///< nanoseconds since an arbitrary epoch (usually Unix)
using Pose = Eigen::Isometry3d;  ///< rigid transform, metres
using Vector6d = Eigen::Matrix<double, 6, 1>;

inline double ToSeconds(TimeNs t) { return static_cast<double>(t) * 1e-9; }
inline TimeNs FromSeconds(double s) { return static_cast<TimeNs>(s * 1e9 + (s >= 0 ? 0.5 : -0.5)); }

}  // namespace vlma
