// Synthetic two-segment motions with a known joint, for the joint tests (ball, hinge,
// diagnosis). A parent swings through a large world rotation along a smooth path; the
// child is attached by a ball joint (three-axis relative rotation), a hinge (rotation
// about one fixed axis) or not at all (an independent motion). Markers are the rigid
// shapes moved by the true poses plus Gaussian noise. The SegmentFits carry either the
// true poses or, like a real rigid fit, per-frame Kabsch of the noisy markers against
// the true shape (registerRigid).
#pragma once

#include <Eigen/Geometry>
#include <cmath>
#include <random>

#include "fitting/rigid_registration.h"
#include "fitting/segment_fit.h"

namespace mocap::fitting::test_support {

enum class PairJoint { Free, Ball, Hinge };

struct PairSpec {
  PairJoint joint = PairJoint::Ball;
  int frames = 300;
  int parent_markers = 6;
  int child_markers = 6;
  double noise_m = 0.0;             // per-axis standard deviation of the marker noise
  double swing_deg = 40.0;          // amplitude of the relative rotation about the main (hinge) axis
  double off_axis_deg = 25.0;       // ball only: amplitude about the two other axes
  bool poses_from_markers = false;  // SegmentFit poses by Kabsch of the noisy markers (else the truth)
  unsigned seed = 7;
};

struct SyntheticPair {
  MarkerMatrix parent_w, child_w;         // 3F x P, with noise
  SegmentFit parent, child;               // true shapes; poses per PairSpec::poses_from_markers
  SegmentMotion parent_truth, child_truth;
  Eigen::Vector3d centre_in_parent, centre_in_child;  // joint centre (hinge: a point on the axis)
  Eigen::Vector3d axis_in_parent, axis_in_child;      // hinge axis, unit, R_p a_p = R_c a_c
};

inline Eigen::Matrix3d rotationFromVector(const Eigen::Vector3d& v) {
  const double angle = v.norm();
  if (angle < 1e-300) return Eigen::Matrix3d::Identity();
  return Eigen::AngleAxisd(angle, v / angle).toRotationMatrix();
}

// Re-expresses a fit in another segment frame: shape' = new_from_old * shape and
// world_from_new = world_from_old * old_from_new. A joint centre d becomes
// new_from_old * d and an axis a becomes new_from_old.linear() * a.
inline SegmentFit changeSegmentFrame(const SegmentFit& fit, const Eigen::Isometry3d& new_from_old) {
  SegmentFit out = fit;
  out.shape_in_segment = (new_from_old.linear() * fit.shape_in_segment).colwise() + new_from_old.translation();
  const Eigen::Isometry3d old_from_new = new_from_old.inverse();
  for (int f = 0; f < fit.motion.frames(); ++f) {
    out.motion.rotation[f] = fit.motion.rotation[f] * old_from_new.linear();
    out.motion.translation[f] = fit.motion.rotation[f] * old_from_new.translation() + fit.motion.translation[f];
  }
  return out;
}

inline SyntheticPair makePair(const PairSpec& spec) {
  constexpr double kPi = 3.14159265358979323846;
  const double deg = kPi / 180.0;
  std::mt19937 rng(spec.seed);
  std::uniform_real_distribution<double> unit(-1.0, 1.0);
  std::normal_distribution<double> noise(0.0, 1.0);
  auto phase = [&] { return kPi * unit(rng); };

  SyntheticPair pair;
  // Segments longer than wide, markers around (not centred on) the origin, the joint at the
  // distal end of the parent and the proximal end of the child.
  auto shape = [&](int markers, double y_offset) {
    Eigen::Matrix3Xd s(3, markers);
    for (int p = 0; p < markers; ++p) s.col(p) = Eigen::Vector3d(0.05 * unit(rng), y_offset + 0.12 * unit(rng), 0.04 * unit(rng));
    return s;
  };
  const Eigen::Matrix3Xd parent_shape = shape(spec.parent_markers, 0.01);
  const Eigen::Matrix3Xd child_shape = shape(spec.child_markers, -0.02);
  pair.centre_in_parent = Eigen::Vector3d(0.012, -0.23, 0.017);
  pair.centre_in_child = Eigen::Vector3d(-0.008, 0.21, 0.011);
  pair.axis_in_parent = Eigen::Vector3d(1.0, 0.25, -0.15).normalized();
  pair.axis_in_child = Eigen::Vector3d(0.9, -0.3, 0.2).normalized();
  const Eigen::Matrix3d child_rest =  // parent_from_child at hinge angle 0: takes a_c to a_p
      Eigen::Quaterniond::FromTwoVectors(pair.axis_in_child, pair.axis_in_parent).toRotationMatrix();
  const Eigen::Matrix3d ball_rest = rotationFromVector(Eigen::Vector3d(0.3, -0.2, 0.4));

  const int frames = spec.frames;
  const Eigen::Vector3d pa(phase(), phase(), phase()), pb(phase(), phase(), phase()), pc(phase(), phase(), phase());
  const Eigen::Vector3d pd(phase(), phase(), phase()), pe(phase(), phase(), phase());
  auto wave = [&](const Eigen::Vector3d& cycles, const Eigen::Vector3d& ph, double t) {
    return Eigen::Vector3d(std::sin(2 * kPi * cycles(0) * t + ph(0)), std::sin(2 * kPi * cycles(1) * t + ph(1)),
                           std::sin(2 * kPi * cycles(2) * t + ph(2)));
  };
  const Eigen::Matrix3d parent_base = rotationFromVector(Eigen::Vector3d(0.2, 1.1, -0.4));
  const Eigen::Matrix3d free_base = rotationFromVector(Eigen::Vector3d(-0.9, 0.3, 0.5));

  pair.parent_truth.resize(frames);
  pair.child_truth.resize(frames);
  for (int f = 0; f < frames; ++f) {
    const double t = frames > 1 ? static_cast<double>(f) / (frames - 1) : 0.0;
    const Eigen::Matrix3d r_p = parent_base * rotationFromVector(60 * deg * wave({1.0, 1.7, 2.3}, pa, t));
    const Eigen::Vector3d t_p = Eigen::Vector3d(1.0, 0.5, 0.9) + wave({0.8, 1.3, 1.9}, pb, t).cwiseProduct(Eigen::Vector3d(0.4, 0.3, 0.15));
    Eigen::Matrix3d r_c;
    Eigen::Vector3d t_c;
    if (spec.joint == PairJoint::Free) {
      r_c = free_base * rotationFromVector(70 * deg * wave({1.3, 0.9, 2.1}, pd, t));
      t_c = Eigen::Vector3d(0.4, -0.3, 1.1) + wave({1.1, 0.7, 1.6}, pe, t).cwiseProduct(Eigen::Vector3d(0.35, 0.4, 0.2));
    } else {
      Eigen::Matrix3d parent_from_child;
      if (spec.joint == PairJoint::Hinge) {
        const double angle = 0.4 + spec.swing_deg * deg * std::sin(2 * kPi * 2.2 * t + pc(0));
        parent_from_child = Eigen::AngleAxisd(angle, pair.axis_in_parent).toRotationMatrix() * child_rest;
      } else {
        const Eigen::Vector3d amplitude(spec.swing_deg * deg, spec.off_axis_deg * deg, spec.off_axis_deg * deg);
        parent_from_child = ball_rest * rotationFromVector(amplitude.cwiseProduct(wave({2.2, 1.45, 3.1}, pc, t)));
      }
      r_c = r_p * parent_from_child;
      t_c = r_p * pair.centre_in_parent + t_p - r_c * pair.centre_in_child;
    }
    pair.parent_truth.rotation[f] = r_p;
    pair.parent_truth.translation[f] = t_p;
    pair.child_truth.rotation[f] = r_c;
    pair.child_truth.translation[f] = t_c;
  }
  pair.parent_truth.valid.assign(frames, 1);
  pair.child_truth.valid.assign(frames, 1);

  auto observe = [&](const Eigen::Matrix3Xd& s, const SegmentMotion& truth) {
    MarkerMatrix w(3 * frames, s.cols());
    for (int f = 0; f < frames; ++f) {
      Eigen::Matrix3Xd x = (truth.rotation[f] * s).colwise() + truth.translation[f];
      for (int p = 0; p < s.cols(); ++p)
        for (int k = 0; k < 3; ++k) x(k, p) += spec.noise_m * noise(rng);
      w.middleRows(3 * f, 3) = x;
    }
    return w;
  };
  pair.parent_w = observe(parent_shape, pair.parent_truth);
  pair.child_w = observe(child_shape, pair.child_truth);

  auto fit = [&](const Eigen::Matrix3Xd& s, const SegmentMotion& truth, const MarkerMatrix& w) {
    SegmentFit out;
    out.shape_in_segment = s;
    out.marker_weights = Eigen::VectorXd::Ones(s.cols());
    out.motion = truth;
    if (spec.poses_from_markers) {
      for (int f = 0; f < frames; ++f) {
        const RigidRegistration reg = registerRigid(s, w.middleRows(3 * f, 3));
        out.motion.rotation[f] = reg.b_from_a.linear();
        out.motion.translation[f] = reg.b_from_a.translation();
        out.motion.valid[f] = reg.ok ? 1 : 0;
      }
    }
    return out;
  };
  pair.parent = fit(parent_shape, pair.parent_truth, pair.parent_w);
  pair.child = fit(child_shape, pair.child_truth, pair.child_w);
  return pair;
}

}  // namespace mocap::fitting::test_support
