#include "fitting/joint_diagnostics.h"

#include <Eigen/Eigenvalues>
#include <Eigen/SVD>
#include <algorithm>
#include <cmath>
#include <functional>
#include <sstream>
#include <stdexcept>
#include <vector>

#include "fitting/ball_joint.h"

namespace mocap::fitting {

namespace {

constexpr double kPi = 3.14159265358979323846;
constexpr int kMinFrames = 10;

std::string format(double value, int precision = 3) {
  std::ostringstream s;
  s.precision(precision);
  s << value;
  return s.str();
}

// Eigenvectors of a Gram matrix, largest eigenvalue first.
Eigen::MatrixXd descendingEigenvectors(const Eigen::MatrixXd& gram, Eigen::VectorXd* eigenvalues) {
  const Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> eig(gram);
  const Eigen::Index n = gram.rows();
  Eigen::MatrixXd v(n, n);
  eigenvalues->resize(n);
  for (Eigen::Index i = 0; i < n; ++i) {
    v.col(i) = eig.eigenvectors().col(n - 1 - i);
    (*eigenvalues)(i) = eig.eigenvalues()(n - 1 - i);
  }
  return v;
}

Eigen::VectorXd sortedDescending(Eigen::VectorXd values, int count) {
  std::sort(values.data(), values.data() + values.size(), std::greater<double>());
  return values.head(std::min<Eigen::Index>(count, values.size()));
}

// Orthonormal-basis coefficients of a segment's rank-4 column space: U_k = W_k V_k diag(1/s_k).
Eigen::MatrixXd rank4Basis(const Eigen::MatrixXd& gram, const char* which) {
  Eigen::VectorXd lambda;
  const Eigen::MatrixXd v = descendingEigenvectors(gram, &lambda);
  // Coplanar markers leave 3 directions; the 4th is then rounding (or noise, when nearly coplanar).
  if (!(lambda(3) > 1e-12 * lambda(0)))
    throw FitError(std::string("joint diagnosis: the ") + which +
                   " markers do not span 3D (4th singular value " + format(std::sqrt(std::max(0.0, lambda(3) / lambda(0)))) +
                   " of the 1st): its block has no rank-4 column space");
  return v.leftCols(4) * lambda.head(4).cwiseSqrt().cwiseInverse().asDiagonal();
}

}  // namespace

bool JointDiagnosisOptions::IsValid(std::string* error) const {
  auto fail = [error](const std::string& message) {
    if (error) *error = message;
    return false;
  };
  if (!(shared_angle_deg > 0.0 && shared_angle_deg < 90.0))
    return fail("JointDiagnosisOptions.shared_angle_deg = " + format(shared_angle_deg) +
                ": expected a value in (0, 90) degrees");
  if (!(min_range_of_motion_deg >= 0.0 && min_range_of_motion_deg <= 360.0))
    return fail("JointDiagnosisOptions.min_range_of_motion_deg = " + format(min_range_of_motion_deg) +
                ": expected a value in [0, 360] degrees");
  return true;
}

const char* suggestedJointName(SuggestedJoint joint) {
  switch (joint) {
    case SuggestedJoint::Free: return "free";
    case SuggestedJoint::Ball: return "ball";
    case SuggestedJoint::Hinge: return "hinge";
  }
  return "?";
}

Eigen::VectorXd singularValuesViaGram(const Eigen::MatrixXd& a, int count) {
  if (count < 1) throw std::invalid_argument("singularValuesViaGram: count must be >= 1");
  Eigen::VectorXd lambda;
  const Eigen::MatrixXd v = descendingEigenvectors(a.transpose() * a, &lambda);
  return sortedDescending((a * v).colwise().norm().transpose(), count);
}

JointDiagnosis diagnoseJoint(const MarkerMatrix& parent_w, const SegmentFit& parent, const MarkerMatrix& child_w,
                             const SegmentFit& child, const JointDiagnosisOptions& options) {
  std::string error;
  if (!options.IsValid(&error)) throw std::invalid_argument("diagnoseJoint: " + error);
  std::vector<std::uint8_t> use = commonValidFrames(parent, child);
  const int all_frames = parent.motion.frames();
  if (parent_w.rows() != 3 * all_frames || child_w.rows() != 3 * all_frames)
    throw std::invalid_argument("diagnoseJoint: marker matrices must have 3 rows per frame of the fits (" +
                                std::to_string(3 * all_frames) + ")");
  const Eigen::Index p1 = parent_w.cols(), p2 = child_w.cols(), markers = p1 + p2;
  if (p1 < 4 || p2 < 4)
    throw FitError("joint diagnosis: each segment needs at least 4 non-coplanar markers (parent " + std::to_string(p1) +
                   ", child " + std::to_string(p2) + ")");

  // Frames complete in both matrices; the range of motion also needs the fits' poses there.
  std::vector<std::uint8_t> complete(all_frames, 0);
  Eigen::Vector3d origin = Eigen::Vector3d::Zero();
  int frames = 0;
  for (int f = 0; f < all_frames; ++f) {
    if (parent_w.middleRows<3>(3 * f).hasNaN() || child_w.middleRows<3>(3 * f).hasNaN()) {
      use[f] = 0;
      continue;
    }
    complete[f] = 1;
    origin += parent_w.middleRows<3>(3 * f).rowwise().sum() + child_w.middleRows<3>(3 * f).rowwise().sum();
    ++frames;
  }
  if (frames < kMinFrames)
    throw FitError("joint diagnosis: " + std::to_string(frames) + " frames have every marker of both segments; at least " +
                   std::to_string(kMinFrames) + " are needed");
  origin /= static_cast<double>(frames) * static_cast<double>(markers);

  JointDiagnosis out;
  out.frames_used = frames;
  out.range_of_motion_deg = relativeRangeOfMotionDeg(parent, child, use);

  // Gram matrices of the origin-centred pair and of the pair registered per segment, one
  // frame at a time into buffers allocated once.
  Eigen::Matrix3Xd centred(3, markers), registered(3, markers);
  auto loadFrame = [&](int f) {
    centred.leftCols(p1) = parent_w.middleRows<3>(3 * f).colwise() - origin;
    centred.rightCols(p2) = child_w.middleRows<3>(3 * f).colwise() - origin;
    const Eigen::Vector3d tp = parent_w.middleRows<3>(3 * f).rowwise().mean();
    const Eigen::Vector3d tc = child_w.middleRows<3>(3 * f).rowwise().mean();
    registered.leftCols(p1) = parent_w.middleRows<3>(3 * f).colwise() - tp;
    registered.rightCols(p2) = child_w.middleRows<3>(3 * f).colwise() - tc;
  };
  Eigen::MatrixXd gram = Eigen::MatrixXd::Zero(markers, markers);
  Eigen::MatrixXd gram_registered = Eigen::MatrixXd::Zero(markers, markers);
  for (int f = 0; f < all_frames; ++f) {
    if (!complete[f]) continue;
    loadFrame(f);
    gram.selfadjointView<Eigen::Lower>().rankUpdate(centred.transpose());
    gram_registered.selfadjointView<Eigen::Lower>().rankUpdate(registered.transpose());
  }

  gram = gram.selfadjointView<Eigen::Lower>();
  gram_registered = gram_registered.selfadjointView<Eigen::Lower>();

  // Singular values: Gram eigenvectors, then |W v_i| in a second pass.
  Eigen::VectorXd lambda, lambda_registered;
  const Eigen::MatrixXd v = descendingEigenvectors(gram, &lambda);
  const Eigen::MatrixXd v_registered = descendingEigenvectors(gram_registered, &lambda_registered);
  Eigen::VectorXd norm2 = Eigen::VectorXd::Zero(markers), norm2_registered = Eigen::VectorXd::Zero(markers);
  Eigen::Matrix3Xd projected(3, markers);
  for (int f = 0; f < all_frames; ++f) {
    if (!complete[f]) continue;
    loadFrame(f);
    projected.noalias() = centred * v;
    norm2 += projected.colwise().squaredNorm().transpose();
    projected.noalias() = registered * v_registered;
    norm2_registered += projected.colwise().squaredNorm().transpose();
  }
  out.pair_singular_values = sortedDescending(norm2.cwiseSqrt(), 9);
  out.registered_pair_singular_values = sortedDescending(norm2_registered.cwiseSqrt(), 7);

  // Principal angles: cosines are the singular values of U_p^T U_c = C_p^T (W_p^T W_c) C_c.
  const Eigen::MatrixXd basis_p = rank4Basis(gram.topLeftCorner(p1, p1), "parent");
  const Eigen::MatrixXd basis_c = rank4Basis(gram.bottomRightCorner(p2, p2), "child");
  const Eigen::Matrix4d cosines = basis_p.transpose() * gram.topRightCorner(p1, p2) * basis_c;
  const Eigen::JacobiSVD<Eigen::Matrix4d> svd(cosines);
  out.principal_angles_deg.resize(4);
  for (int i = 0; i < 4; ++i)
    out.principal_angles_deg(i) = std::acos(std::clamp(svd.singularValues()(i), 0.0, 1.0)) * 180.0 / kPi;

  int shared = 0;
  while (shared < 4 && out.principal_angles_deg(shared) < options.shared_angle_deg) ++shared;
  std::string angles;
  for (int i = 0; i < 4; ++i) angles += (i ? ", " : "") + format(out.principal_angles_deg(i));
  const std::string counted = std::to_string(shared) + " of 4 principal angles under " + format(options.shared_angle_deg) +
                              " deg (" + angles + " deg)";
  if (out.range_of_motion_deg < options.min_range_of_motion_deg) {
    out.suggested = SuggestedJoint::Free;
    out.reason = "not determined: relative range of motion " + format(out.range_of_motion_deg) + " deg < " +
                 format(options.min_range_of_motion_deg) + " deg; " + counted;
  } else if (shared >= 3) {
    out.suggested = SuggestedJoint::Free;
    out.reason = "not determined: the segments move almost as one body; " + counted;
  } else {
    out.suggested = shared == 0 ? SuggestedJoint::Free : shared == 1 ? SuggestedJoint::Ball : SuggestedJoint::Hinge;
    out.reason = std::string(suggestedJointName(out.suggested)) + ": " + counted;
  }
  return out;
}

}  // namespace mocap::fitting
