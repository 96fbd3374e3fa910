#include "fitting/ball_joint.h"

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cmath>
#include <sstream>
#include <stdexcept>

#include "fitting/factorization_math.h"

namespace mocap::fitting {

namespace {

constexpr double kPi = 3.14159265358979323846;
constexpr int kMinFrames = 10;

double toDeg(double rad) { return rad * 180.0 / kPi; }

// Angle of a rotation matrix; atan2 keeps small angles accurate, unlike acos of the trace.
double rotationAngle(const Eigen::Matrix3d& r) {
  const Eigen::Vector3d v(r(2, 1) - r(1, 2), r(0, 2) - r(2, 0), r(1, 0) - r(0, 1));
  return std::atan2(0.5 * v.norm(), 0.5 * (r.trace() - 1.0));
}

std::string format(double value) {
  std::ostringstream s;
  s.precision(3);
  s << value;
  return s.str();
}

double shapeSquaredSpread(const Eigen::Matrix3Xd& shape) {
  if (shape.cols() == 0) return 0.0;
  const Eigen::Vector3d centroid = shape.rowwise().mean();
  return (shape.colwise() - centroid).squaredNorm();
}

}  // namespace

bool JointFitOptions::IsValid(std::string* error) const {
  auto fail = [error](const std::string& message) {
    if (error) *error = message;
    return false;
  };
  if (!(min_range_of_motion_deg >= 0.0 && min_range_of_motion_deg <= 360.0))
    return fail("JointFitOptions.min_range_of_motion_deg = " + format(min_range_of_motion_deg) +
                ": expected a value in [0, 360] degrees");
  if (!(length_scale_m >= 0.0 && std::isfinite(length_scale_m)))
    return fail("JointFitOptions.length_scale_m = " + format(length_scale_m) +
                ": expected 0 (automatic) or a finite length > 0 in metres");
  if (!(min_off_axis_deg >= 0.0 && min_off_axis_deg < 90.0))
    return fail("JointFitOptions.min_off_axis_deg = " + format(min_off_axis_deg) +
                ": expected a value in [0, 90) degrees");
  if (!(min_singular_ratio >= 1.0 && std::isfinite(min_singular_ratio)))
    return fail("JointFitOptions.min_singular_ratio = " + format(min_singular_ratio) +
                ": expected a finite ratio >= 1 (1 disables the test)");
  if (!(clear_off_axis_deg >= min_off_axis_deg && clear_off_axis_deg <= 180.0))
    return fail("JointFitOptions.clear_off_axis_deg = " + format(clear_off_axis_deg) +
                ": expected a value in [min_off_axis_deg, 180] degrees");
  return true;
}

std::vector<std::uint8_t> commonValidFrames(const SegmentFit& parent, const SegmentFit& child) {
  const SegmentMotion& p = parent.motion;
  const SegmentMotion& c = child.motion;
  if (p.frames() != c.frames())
    throw std::invalid_argument("joint fit: parent has " + std::to_string(p.frames()) + " frames, child " +
                                std::to_string(c.frames()));
  if (static_cast<int>(p.rotation.size()) != p.frames() || static_cast<int>(p.translation.size()) != p.frames() ||
      static_cast<int>(c.rotation.size()) != c.frames() || static_cast<int>(c.translation.size()) != c.frames())
    throw std::invalid_argument("joint fit: a SegmentMotion's rotation/translation/valid sizes differ");
  std::vector<std::uint8_t> use(p.frames(), 0);
  for (int f = 0; f < p.frames(); ++f) use[f] = p.valid[f] != 0 && c.valid[f] != 0;
  return use;
}

double relativeRangeOfMotionDeg(const SegmentFit& parent, const SegmentFit& child,
                                const std::vector<std::uint8_t>& use) {
  const SegmentMotion& p = parent.motion;
  const SegmentMotion& c = child.motion;
  if (static_cast<int>(use.size()) != p.frames() || p.frames() != c.frames())
    throw std::invalid_argument("relativeRangeOfMotionDeg: use must have one entry per frame of both fits");
  Eigen::Matrix3d sum = Eigen::Matrix3d::Zero();
  int count = 0;
  for (int f = 0; f < p.frames(); ++f) {
    if (!use[f]) continue;
    sum.noalias() += p.rotation[f].transpose() * c.rotation[f];
    ++count;
  }
  if (count == 0) return 0.0;
  const Eigen::Matrix3d mean_t = projectToSO3(sum).transpose();
  std::vector<double> angles;
  angles.reserve(count);
  for (int f = 0; f < p.frames(); ++f)
    if (use[f]) angles.push_back(rotationAngle(mean_t * p.rotation[f].transpose() * c.rotation[f]));
  const int k = std::clamp(static_cast<int>(std::ceil(0.95 * count)) - 1, 0, count - 1);
  std::nth_element(angles.begin(), angles.begin() + k, angles.end());
  return 2.0 * toDeg(angles[k]);
}

double relativeRangeOfMotionDeg(const SegmentFit& parent, const SegmentFit& child) {
  return relativeRangeOfMotionDeg(parent, child, commonValidFrames(parent, child));
}

double jointLengthScale(const SegmentFit& parent, const SegmentFit& child, const JointFitOptions& options) {
  if (options.length_scale_m > 0.0) return options.length_scale_m;
  const Eigen::Index markers = parent.shape_in_segment.cols() + child.shape_in_segment.cols();
  const double spread = shapeSquaredSpread(parent.shape_in_segment) + shapeSquaredSpread(child.shape_in_segment);
  if (markers == 0 || !(spread > 0.0)) return 1.0;
  return std::sqrt(spread / static_cast<double>(markers));
}

BallJointFit fitBallJoint(const SegmentFit& parent, const SegmentFit& child, BallSolver solver,
                          const JointFitOptions& options) {
  std::string error;
  if (!options.IsValid(&error)) throw std::invalid_argument("fitBallJoint: " + error);
  const std::vector<std::uint8_t> use = commonValidFrames(parent, child);
  const int frames = static_cast<int>(std::count(use.begin(), use.end(), 1));
  if (frames < kMinFrames)
    throw FitError("ball joint: " + std::to_string(frames) + " frames are valid in both segments; at least " +
                   std::to_string(kMinFrames) + " are needed");
  BallJointFit fit;
  fit.frames_used = frames;
  fit.range_of_motion_deg = relativeRangeOfMotionDeg(parent, child, use);
  if (fit.range_of_motion_deg < options.min_range_of_motion_deg)
    throw FitError("ball joint: the relative rotation covers " + format(fit.range_of_motion_deg) +
                   " deg, below min_range_of_motion_deg = " + format(options.min_range_of_motion_deg) +
                   " deg: too little motion to locate the centre");
  const double scale = jointLengthScale(parent, child, options);

  const SegmentMotion& p = parent.motion;
  const SegmentMotion& c = child.motion;
  Eigen::Matrix<double, 7, 7> normal = Eigen::Matrix<double, 7, 7>::Zero();
  Eigen::Matrix<double, 6, 1> rhs = Eigen::Matrix<double, 6, 1>::Zero();  // SCoRE: [R_p -R_c]^T (t_c - t_p)
  for (int f = 0; f < p.frames(); ++f) {
    if (!use[f]) continue;
    Eigen::Matrix<double, 3, 7> a;
    a << p.rotation[f], -c.rotation[f], (p.translation[f] - c.translation[f]) / scale;
    normal.noalias() += a.transpose() * a;
    rhs.noalias() += a.leftCols<6>().transpose() * (c.translation[f] - p.translation[f]);
  }

  const Eigen::Matrix<double, 6, 6> rotational = normal.topLeftCorner<6, 6>();
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix<double, 6, 6>> eig6(rotational);
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix<double, 7, 7>> eig7(normal);
  const double off_axis_deg = toDeg(std::sqrt(2.0 * std::max(0.0, eig6.eigenvalues()(0)) / frames));
  const double s6 = std::sqrt(std::max(0.0, eig7.eigenvalues()(1)));
  const double s7 = std::sqrt(std::max(0.0, eig7.eigenvalues()(0)));
  const bool flat = off_axis_deg < options.min_off_axis_deg;
  // Above clear_off_axis_deg the motion is plainly not planar, and a low s6 / s7 means an
  // inconsistent system (soft-tissue artefact), not a line of centres.
  const bool ratio_applies = off_axis_deg < options.clear_off_axis_deg;
  if (flat || (ratio_applies && s6 < options.min_singular_ratio * s7))
    throw FitError("ball joint: the relative rotation turns about one axis only (RMS off-axis rotation " +
                   format(off_axis_deg) + " deg, min_off_axis_deg " + format(options.min_off_axis_deg) +
                   "; s6/s7 = " + (flat ? std::string("n/a") : format(s6 / std::max(s7, 1e-300))) +
                   ", min_singular_ratio " + format(options.min_singular_ratio) +
                   "), so the centre is a line, not a point: fit it as a hinge or move the joint in more than one plane");

  if (solver == BallSolver::TotalLeastSquares) {
    const Eigen::Matrix<double, 7, 1> v = eig7.eigenvectors().col(0);
    // A null vector with a vanishing last entry is a centre at infinity: no rotation links the gap.
    if (!(std::abs(v(6)) > 1e-9)) throw FitError("ball joint: the total-least-squares solution has no finite centre");
    fit.centre_in_parent = scale * v.head<3>() / v(6);
    fit.centre_in_child = scale * v.segment<3>(3) / v(6);
    fit.singular_values.resize(7);
    for (int i = 0; i < 7; ++i) fit.singular_values(i) = std::sqrt(std::max(0.0, eig7.eigenvalues()(6 - i)));
  } else {
    // Pseudo-inverse; the tests above already bound the smallest eigenvalue away from 0.
    const double tol = 1e-12 * eig6.eigenvalues()(5);
    Eigen::Matrix<double, 6, 1> x = Eigen::Matrix<double, 6, 1>::Zero();
    for (int i = 0; i < 6; ++i) {
      const double lambda = eig6.eigenvalues()(i);
      if (lambda > tol) x += eig6.eigenvectors().col(i) * (eig6.eigenvectors().col(i).dot(rhs) / lambda);
    }
    fit.centre_in_parent = x.head<3>();
    fit.centre_in_child = x.tail<3>();
    fit.singular_values.resize(6);
    for (int i = 0; i < 6; ++i) fit.singular_values(i) = std::sqrt(std::max(0.0, eig6.eigenvalues()(5 - i)));
  }

  double gap2 = 0.0;
  for (int f = 0; f < p.frames(); ++f) {
    if (!use[f]) continue;
    gap2 += ((p.rotation[f] * fit.centre_in_parent + p.translation[f]) -
             (c.rotation[f] * fit.centre_in_child + c.translation[f]))
                .squaredNorm();
  }
  fit.rms_gap_m = std::sqrt(gap2 / frames);
  return fit;
}

Eigen::Vector3d ballCentreInWorld(const BallJointFit& joint, const SegmentFit& parent, const SegmentFit& child,
                                  int frame, double* gap_m) {
  if (frame < 0 || frame >= parent.motion.frames() || frame >= child.motion.frames())
    throw std::invalid_argument("ballCentreInWorld: frame " + std::to_string(frame) + " out of range");
  if (!parent.motion.valid[frame] || !child.motion.valid[frame])
    throw std::invalid_argument("ballCentreInWorld: frame " + std::to_string(frame) + " is not valid in both fits");
  const Eigen::Vector3d from_parent =
      parent.motion.rotation[frame] * joint.centre_in_parent + parent.motion.translation[frame];
  const Eigen::Vector3d from_child = child.motion.rotation[frame] * joint.centre_in_child + child.motion.translation[frame];
  if (gap_m) *gap_m = (from_parent - from_child).norm();
  return 0.5 * (from_parent + from_child);
}

}  // namespace mocap::fitting
