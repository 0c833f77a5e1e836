#pragma once
/// SE(3)/SO(3) helpers on Eigen types. Tangent vectors are ordered [rho (m); phi (rad)],
/// i.e. translation part first. All functions are pure and thread-safe.

#include <Eigen/Core>
#include <Eigen/Geometry>

#include "core/types.h"

namespace vlma {

Eigen::Matrix3d Skew(const Eigen::Vector3d& v);
/// Rodrigues: rotation vector (rad) -> rotation matrix.
Eigen::Matrix3d ExpSO3(const Eigen::Vector3d& phi);
/// Rotation matrix -> rotation vector (rad), |phi| <= pi.
Eigen::Vector3d LogSO3(const Eigen::Matrix3d& R);
/// Exponential map of se(3) (with the left Jacobian coupling).
Pose ExpSE3(const Vector6d& xi);
Vector6d LogSE3(const Pose& T);

/// Pose from translation and a quaternion (normalised here).
Pose MakePose(const Eigen::Vector3d& t, const Eigen::Quaterniond& q);
/// Pose from translation and roll/pitch/yaw (rad; R = Rz(yaw) Ry(pitch) Rx(roll)).
Pose MakePose(const Eigen::Vector3d& t, double roll, double pitch, double yaw);
/// Yaw (rad) of the rotation's x axis projected on the xy plane.
double Yaw(const Eigen::Matrix3d& R);

/// Linear interpolation of translation, SLERP of rotation; alpha in [0, 1].
Pose Interpolate(const Pose& a, const Pose& b, double alpha);

/// Rotation angle of T in degrees / translation norm in metres.
double RotationAngleDeg(const Pose& T);
double TranslationNorm(const Pose& T);
/// Every entry finite and the rotation block orthonormal within tol.
bool IsValidPose(const Pose& T, double tol = 1e-6);

}  // namespace vlma
