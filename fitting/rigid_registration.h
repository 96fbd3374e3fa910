// Rigid registration of corresponding point sets (Kabsch / Umeyama without scale).
//
// Given points a_i and b_i with weights w_i, finds the rotation R and translation t
// minimising sum_i w_i |R a_i + t - b_i|^2: centre both sets on their weighted
// means, take the SVD U S V^T of the weighted cross-covariance sum w_i b_i a_i^T, and
// set R = U diag(1, 1, det(U V^T)) V^T so that R is a proper rotation (Kabsch 1976,
// Umeyama 1991).
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>

namespace mocap::fitting {

struct RigidRegistration {
  Eigen::Isometry3d b_from_a = Eigen::Isometry3d::Identity();
  double rms = 0.0;  // weighted RMS of |R a_i + t - b_i|
  bool ok = false;   // false when fewer than 3 points or the set is degenerate (collinear)
};

// a and b are 3 x N with corresponding columns; weights empty means all 1.
RigidRegistration registerRigid(const Eigen::Matrix3Xd& a, const Eigen::Matrix3Xd& b,
                                const Eigen::VectorXd& weights = Eigen::VectorXd());

}  // namespace mocap::fitting
