#include "fitting/rigid_registration.h"

#include <Eigen/SVD>
#include <cmath>

namespace mocap::fitting {

RigidRegistration registerRigid(const Eigen::Matrix3Xd& a, const Eigen::Matrix3Xd& b,
                                const Eigen::VectorXd& weights) {
  RigidRegistration result;
  const Eigen::Index n = a.cols();
  if (n < 3 || b.cols() != n) return result;
  const Eigen::VectorXd w = weights.size() == n ? weights : Eigen::VectorXd::Ones(n);
  const double total = w.sum();
  if (!(total > 0)) return result;
  const Eigen::Vector3d mean_a = (a * w) / total;
  const Eigen::Vector3d mean_b = (b * w) / total;
  const Eigen::Matrix3Xd ca = a.colwise() - mean_a;
  const Eigen::Matrix3Xd cb = b.colwise() - mean_b;
  const Eigen::Matrix3d cov = cb * w.asDiagonal() * ca.transpose();
  Eigen::JacobiSVD<Eigen::Matrix3d> svd(cov, Eigen::ComputeFullU | Eigen::ComputeFullV);
  const Eigen::Vector3d s = svd.singularValues();
  // Collinear (or coincident) points leave the rotation about their line free.
  if (!(s(1) > 1e-12 * std::max(1.0, s(0)))) return result;
  Eigen::Matrix3d d = Eigen::Matrix3d::Identity();
  d(2, 2) = (svd.matrixU() * svd.matrixV().transpose()).determinant() < 0 ? -1.0 : 1.0;
  const Eigen::Matrix3d r = svd.matrixU() * d * svd.matrixV().transpose();
  result.b_from_a.linear() = r;
  result.b_from_a.translation() = mean_b - r * mean_a;
  const Eigen::Matrix3Xd residual = ((r * a).colwise() + result.b_from_a.translation()) - b;
  result.rms = std::sqrt((residual.colwise().squaredNorm().transpose().array() * w.array()).sum() / total);
  result.ok = true;
  return result;
}

}  // namespace mocap::fitting
