#include "core/se3.h"

#include <cmath>

namespace vlma {

Eigen::Matrix3d Skew(const Eigen::Vector3d& v) {
  Eigen::Matrix3d S;
  S << 0, -v.z(), v.y(), v.z(), 0, -v.x(), -v.y(), v.x(), 0;
  return S;
}

Eigen::Matrix3d ExpSO3(const Eigen::Vector3d& phi) {
  const double angle = phi.norm();
  if (angle < 1e-12) return Eigen::Matrix3d::Identity() + Skew(phi);
  return Eigen::AngleAxisd(angle, phi / angle).toRotationMatrix();
}

Eigen::Vector3d LogSO3(const Eigen::Matrix3d& R) {
  const Eigen::AngleAxisd aa(Eigen::Quaterniond(R).normalized());
  double angle = aa.angle();
  Eigen::Vector3d axis = aa.axis();
  if (angle > M_PI) {
    angle = 2.0 * M_PI - angle;
    axis = -axis;
  }
  return axis * angle;
}

namespace {
// Left Jacobian of SO(3) and its inverse.
Eigen::Matrix3d LeftJacobian(const Eigen::Vector3d& phi) {
  const double a = phi.norm();
  const Eigen::Matrix3d S = Skew(phi);
  if (a < 1e-8) return Eigen::Matrix3d::Identity() + 0.5 * S;
  return Eigen::Matrix3d::Identity() + (1 - std::cos(a)) / (a * a) * S +
         (a - std::sin(a)) / (a * a * a) * S * S;
}
Eigen::Matrix3d LeftJacobianInverse(const Eigen::Vector3d& phi) {
  const double a = phi.norm();
  const Eigen::Matrix3d S = Skew(phi);
  if (a < 1e-8) return Eigen::Matrix3d::Identity() - 0.5 * S;
  const double k = 1.0 / (a * a) - (1 + std::cos(a)) / (2 * a * std::sin(a));
  return Eigen::Matrix3d::Identity() - 0.5 * S + k * S * S;
}
}  // namespace

Pose ExpSE3(const Vector6d& xi) {
  const Eigen::Vector3d rho = xi.head<3>();
  const Eigen::Vector3d phi = xi.tail<3>();
  Pose T = Pose::Identity();
  T.linear() = ExpSO3(phi);
  T.translation() = LeftJacobian(phi) * rho;
  return T;
}

Vector6d LogSE3(const Pose& T) {
  const Eigen::Vector3d phi = LogSO3(T.linear());
  Vector6d xi;
  xi.head<3>() = LeftJacobianInverse(phi) * T.translation();
  xi.tail<3>() = phi;
  return xi;
}

Pose MakePose(const Eigen::Vector3d& t, const Eigen::Quaterniond& q) {
  Pose T = Pose::Identity();
  T.linear() = q.normalized().toRotationMatrix();
  T.translation() = t;
  return T;
}

Pose MakePose(const Eigen::Vector3d& t, double roll, double pitch, double yaw) {
  Pose T = Pose::Identity();
  T.linear() = (Eigen::AngleAxisd(yaw, Eigen::Vector3d::UnitZ()) *
                Eigen::AngleAxisd(pitch, Eigen::Vector3d::UnitY()) *
                Eigen::AngleAxisd(roll, Eigen::Vector3d::UnitX()))
                   .toRotationMatrix();
  T.translation() = t;
  return T;
}

double Yaw(const Eigen::Matrix3d& R) { return std::atan2(R(1, 0), R(0, 0)); }

Pose Interpolate(const Pose& a, const Pose& b, double alpha) {
  const Eigen::Quaterniond qa(a.linear()), qb(b.linear());
  Pose T = Pose::Identity();
  T.linear() = qa.slerp(alpha, qb).normalized().toRotationMatrix();
  T.translation() = (1.0 - alpha) * a.translation() + alpha * b.translation();
  return T;
}

double RotationAngleDeg(const Pose& T) {
  return LogSO3(T.linear()).norm() * 180.0 / M_PI;
}

double TranslationNorm(const Pose& T) { return T.translation().norm(); }

bool IsValidPose(const Pose& T, double tol) {
  if (!T.matrix().allFinite()) return false;
  const Eigen::Matrix3d R = T.linear();
  if (!(R.transpose() * R).isApprox(Eigen::Matrix3d::Identity(), tol)) return false;
  return std::abs(R.determinant() - 1.0) < 10 * tol;
}

}  // namespace vlma
