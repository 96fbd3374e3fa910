#include "fitting/hinge_joint.h"

#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <Eigen/SVD>
#include <cmath>
#include <limits>
#include <string>

#include "fitting/articulated_test_support.h"

namespace mocap::fitting {
namespace {

using test_support::makePair;
using test_support::PairJoint;
using test_support::PairSpec;
using test_support::SyntheticPair;

PairSpec hingeSpec(double noise_m = 0.0) {
  PairSpec spec;
  spec.joint = PairJoint::Hinge;
  spec.noise_m = noise_m;
  spec.poses_from_markers = noise_m > 0;
  return spec;
}

double angleBetween(const Eigen::Vector3d& a, const Eigen::Vector3d& b) {
  return std::atan2(a.cross(b).norm(), a.dot(b));
}

double distanceToLine(const Eigen::Vector3d& x, const Eigen::Vector3d& point, const Eigen::Vector3d& direction) {
  const Eigen::Vector3d u = direction.normalized();
  const Eigen::Vector3d d = x - point;
  return (d - d.dot(u) * u).norm();
}

// Registered per segment on the unweighted centroids, parent columns first.
Eigen::MatrixXd registeredPair(const SyntheticPair& pair) {
  const Eigen::Index p1 = pair.parent_w.cols(), p2 = pair.child_w.cols();
  Eigen::MatrixXd a(pair.parent_w.rows(), p1 + p2);
  for (Eigen::Index f = 0; f < pair.parent_w.rows() / 3; ++f) {
    const Eigen::Matrix3Xd wp = pair.parent_w.middleRows(3 * f, 3), wc = pair.child_w.middleRows(3 * f, 3);
    a.block(3 * f, 0, 3, p1) = wp.colwise() - wp.rowwise().mean();
    a.block(3 * f, p1, 3, p2) = wc.colwise() - wc.rowwise().mean();
  }
  return a;
}

// The true axis point nearest the centroid of all markers, found in the world at frame 0
// (independently of the fit's formula), expressed in the parent and child frames.
void expectedAxisPoint(const SyntheticPair& pair, Eigen::Vector3d* in_parent, Eigen::Vector3d* in_child) {
  const Eigen::Matrix3d rp = pair.parent_truth.rotation[0], rc = pair.child_truth.rotation[0];
  const Eigen::Vector3d tp = pair.parent_truth.translation[0], tc = pair.child_truth.translation[0];
  const Eigen::Vector3d centroid =
      (((rp * pair.parent.shape_in_segment).colwise() + tp).rowwise().sum() +
       ((rc * pair.child.shape_in_segment).colwise() + tc).rowwise().sum()) /
      static_cast<double>(pair.parent.shape_in_segment.cols() + pair.child.shape_in_segment.cols());
  const Eigen::Vector3d p0 = rp * pair.centre_in_parent + tp, u = rp * pair.axis_in_parent;
  const Eigen::Vector3d nearest = p0 + (centroid - p0).dot(u) * u;
  *in_parent = rp.transpose() * (nearest - tp);
  *in_child = rc.transpose() * (nearest - tc);
}

TEST(SplitHingePair, RegisteredHingePairHasRankFive) {
  const Eigen::VectorXd hinge = Eigen::BDCSVD<Eigen::MatrixXd>(registeredPair(makePair(hingeSpec()))).singularValues();
  // Exact data: s6 is rounding (measured 2e-15 relative). s5 is the weakest real direction
  // (measured 0.084 of s1 with 6 markers, 0.005 with 4): a +-40 deg swing moves c4, c5 out
  // of span(c2, c3) partly only at second order.
  EXPECT_LT(hinge(5), 1e-12 * hinge(0));
  EXPECT_GT(hinge(4), 1e-3 * hinge(0));
  const Eigen::VectorXd ball = Eigen::BDCSVD<Eigen::MatrixXd>(registeredPair(makePair(PairSpec{}))).singularValues();
  EXPECT_GT(ball(5), 1e-3 * ball(0));  // a ball pair registered: rank 6
}

TEST(SplitHingePair, THYieldsTheBlockZeros) {
  const auto pair = makePair(hingeSpec());
  const int p1 = static_cast<int>(pair.parent_w.cols()), p2 = static_cast<int>(pair.child_w.cols());
  const HingeSubspaceSplit split = splitHingePair(registeredPair(pair), p1);
  const double scale = split.shape.cwiseAbs().maxCoeff();
  // Rows 2-3 (0-based 1-2) vanish on the child, 4-5 on the parent; rounding only (measured 2e-15, 7e-15).
  EXPECT_LT(split.shape.block(1, p1, 2, p2).cwiseAbs().maxCoeff(), 1e-12 * scale);
  EXPECT_LT(split.shape.block(3, 0, 2, p1).cwiseAbs().maxCoeff(), 1e-12 * scale);
  // The other blocks carry the shape.
  EXPECT_GT(split.shape.block(1, 0, 2, p1).cwiseAbs().maxCoeff(), 0.1 * scale);
  EXPECT_GT(split.shape.block(3, p1, 2, p2).cwiseAbs().maxCoeff(), 0.1 * scale);
  // M S reproduces the registered pair.
  const Eigen::MatrixXd a = registeredPair(pair);
  EXPECT_LT((split.motion * split.shape - a).norm(), 1e-12 * a.norm());
}

TEST(HingeNullVector, FindsTheAxisBeforeTheMetricUpgrade) {
  const auto pair = makePair(hingeSpec());
  const int frames = 300;
  const int p1 = static_cast<int>(pair.parent_w.cols());
  const HingeSubspaceSplit split = splitHingePair(registeredPair(pair), p1);
  Eigen::Matrix3Xd t1(3, frames), gap(3, frames);
  for (int f = 0; f < frames; ++f) {
    t1.col(f) = pair.parent_w.middleRows(3 * f, 3).rowwise().mean();
    gap.col(f) = pair.child_w.middleRows(3 * f, 3).rowwise().mean() - t1.col(f);
  }
  // Affine gauge: M's columns are not rotations, yet the world line comes out exact.
  const Eigen::Matrix<double, 5, 1> d = hingeNullVector(split.motion, gap, 0.1);
  double worst_angle = 0, worst_distance = 0;
  for (int f = 0; f < frames; ++f) {
    const Eigen::Matrix<double, 3, 5> m = split.motion.middleRows(3 * f, 3);
    const Eigen::Vector3d point = t1.col(f) + m.col(1) * d(1) + m.col(2) * d(2);
    const Eigen::Vector3d true_point =
        pair.parent_truth.rotation[f] * pair.centre_in_parent + pair.parent_truth.translation[f];
    const Eigen::Vector3d true_axis = pair.parent_truth.rotation[f] * pair.axis_in_parent;
    worst_angle = std::max(worst_angle, std::min(angleBetween(m.col(0), true_axis), angleBetween(-m.col(0), true_axis)));
    worst_distance = std::max(worst_distance, distanceToLine(point, true_point, true_axis));
  }
  EXPECT_LT(worst_angle, 1e-9);     // rad; rounding only
  EXPECT_LT(worst_distance, 1e-9);  // m
}

TEST(FitHingeFactorization, RecoversAxisAndAxisPointNoiseFree) {
  const auto pair = makePair(hingeSpec());
  const HingeJointFit fit = fitHingeFactorization(pair.parent_w, pair.parent, pair.child_w, pair.child);
  // Sign rule: the true axes have their largest component (x) positive, as the rule wants.
  EXPECT_LT(angleBetween(fit.axis_in_parent, pair.axis_in_parent), 1e-9);
  EXPECT_LT(angleBetween(fit.axis_in_child, pair.axis_in_child), 1e-9);
  EXPECT_NEAR(fit.axis_in_parent.norm(), 1.0, 1e-12);
  Eigen::Vector3d expected_parent, expected_child;
  expectedAxisPoint(pair, &expected_parent, &expected_child);
  EXPECT_LT(distanceToLine(fit.centre_in_parent, pair.centre_in_parent, pair.axis_in_parent), 1e-9);
  EXPECT_LT((fit.centre_in_parent - expected_parent).norm(), 1e-9);
  EXPECT_LT((fit.centre_in_child - expected_child).norm(), 1e-9);
  EXPECT_LT(fit.rms_gap_m, 1e-9);
  EXPECT_LT(fit.rms_axis_deg, 1e-7);
  EXPECT_EQ(fit.frames_used, 300);
  EXPECT_NEAR(fit.range_of_motion_deg, 80.0, 3.0);  // +-40 deg swing
  ASSERT_EQ(fit.singular_values.size(), 6);
  EXPECT_LT(fit.singular_values(5), 1e-12 * fit.singular_values(0));  // |a v_6|: rank 5 resolved
}

TEST(FitHingeSara, RecoversTheSameAxisNoiseFree) {
  const auto pair = makePair(hingeSpec());
  const HingeJointFit sara = fitHingeSara(pair.parent, pair.child);
  const HingeJointFit factor = fitHingeFactorization(pair.parent_w, pair.parent, pair.child_w, pair.child);
  EXPECT_LT(angleBetween(sara.axis_in_parent, pair.axis_in_parent), 1e-9);
  EXPECT_LT(angleBetween(sara.axis_in_child, pair.axis_in_child), 1e-9);
  EXPECT_LT((sara.axis_in_parent - factor.axis_in_parent).norm(), 1e-9);
  // Both report the axis point nearest the markers' centroid: the same point.
  EXPECT_LT((sara.centre_in_parent - factor.centre_in_parent).norm(), 1e-9);
  EXPECT_LT((sara.centre_in_child - factor.centre_in_child).norm(), 1e-9);
  EXPECT_LT(sara.rms_gap_m, 1e-9);
  ASSERT_EQ(sara.singular_values.size(), 6);
  EXPECT_LT(sara.singular_values(5), 1e-6 * sara.singular_values(0));  // through the 6x6 normal matrix
}

TEST(FitHingeFactorization, AxisWithinTenthOfADegreeAtHalfMillimetreNoise) {
  for (int markers : {4, 8}) {
    PairSpec spec = hingeSpec(0.5e-3);
    spec.parent_markers = spec.child_markers = markers;
    const auto pair = makePair(spec);
    const HingeJointFit factor = fitHingeFactorization(pair.parent_w, pair.parent, pair.child_w, pair.child);
    const HingeJointFit sara = fitHingeSara(pair.parent, pair.child);
    for (const HingeJointFit* fit : {&factor, &sara}) {
      // Measured (axis / point-to-axis): 4 markers 0.065 deg / 0.27 mm (factorization),
      // 0.050 deg / 0.14 mm (SARA); 8 markers 0.015 / 0.076 and 0.019 / 0.065. Ehrig 2007:
      // nearly all axis methods within 1 mm RMS at 90 deg range of motion.
      EXPECT_LT(angleBetween(fit->axis_in_parent, pair.axis_in_parent) * 180 / 3.14159265358979, 0.1) << markers;
      EXPECT_LT(angleBetween(fit->axis_in_child, pair.axis_in_child) * 180 / 3.14159265358979, 0.1) << markers;
      EXPECT_LT(distanceToLine(fit->centre_in_parent, pair.centre_in_parent, pair.axis_in_parent), 1e-3) << markers;
      // The Kabsch poses' own noise shows in the per-frame axis angle (~1 deg with 4 markers).
      EXPECT_GT(fit->rms_axis_deg, 0.01);
      EXPECT_LT(fit->rms_axis_deg, 2.0);
    }
  }
}

TEST(FitHingeFactorization, ZeroWeightIgnoresANonRigidMarker) {
  auto pair = makePair(hingeSpec());
  // Child marker 2 slides 15 mm back and forth on the skin: not rigid.
  for (int f = 0; f < 300; ++f) pair.child_w(3 * f + 1, 2) += 0.015 * std::sin(0.1 * f);
  const HingeJointFit unweighted = fitHingeFactorization(pair.parent_w, pair.parent, pair.child_w, pair.child);
  pair.child.marker_weights(2) = 0.0;
  const HingeJointFit weighted = fitHingeFactorization(pair.parent_w, pair.parent, pair.child_w, pair.child);
  EXPECT_LT(angleBetween(weighted.axis_in_parent, pair.axis_in_parent), 1e-9);
  EXPECT_LT(distanceToLine(weighted.centre_in_parent, pair.centre_in_parent, pair.axis_in_parent), 1e-9);
  // With weight 1 the sliding marker biases the axis far beyond rounding.
  EXPECT_GT(angleBetween(unweighted.axis_in_parent, pair.axis_in_parent), 1e-5);
}

TEST(FitHingeFactorization, SkipsAndCountsInvalidOrIncompleteFrames) {
  auto pair = makePair(hingeSpec());
  int expected = 0;
  for (int f = 0; f < 300; ++f) {
    const bool parent_ok = f % 9 != 4, complete = f % 13 != 6;
    if (!parent_ok) pair.parent.motion.valid[f] = 0;
    if (!complete) pair.child_w(3 * f, 1) = pair.child_w(3 * f + 1, 1) = pair.child_w(3 * f + 2, 1) =
        std::numeric_limits<double>::quiet_NaN();
    expected += parent_ok && complete;
  }
  const HingeJointFit fit = fitHingeFactorization(pair.parent_w, pair.parent, pair.child_w, pair.child);
  EXPECT_EQ(fit.frames_used, expected);
  EXPECT_LT(angleBetween(fit.axis_in_parent, pair.axis_in_parent), 1e-9);
  EXPECT_LT(distanceToLine(fit.centre_in_parent, pair.centre_in_parent, pair.axis_in_parent), 1e-9);
  pair.parent.motion.valid.assign(300, 0);
  for (int f = 0; f < 9; ++f) pair.parent.motion.valid[f] = 1;
  EXPECT_THROW(fitHingeSara(pair.parent, pair.child), FitError);
}

TEST(FitHingeFactorization, ResultFollowsSegmentFrameChanges) {
  const auto pair = makePair(hingeSpec(0.5e-3));
  Eigen::Isometry3d new_from_parent = Eigen::Isometry3d::Identity();
  new_from_parent.linear() = Eigen::AngleAxisd(2.2, Eigen::Vector3d(1, -1, 3).normalized()).toRotationMatrix();
  new_from_parent.translation() = Eigen::Vector3d(0.1, 0.25, -0.3);
  Eigen::Isometry3d new_from_child = Eigen::Isometry3d::Identity();
  new_from_child.linear() = Eigen::AngleAxisd(-0.8, Eigen::Vector3d(0, 1, 1).normalized()).toRotationMatrix();
  new_from_child.translation() = Eigen::Vector3d(-0.2, 0.05, 0.15);
  const SegmentFit parent2 = test_support::changeSegmentFrame(pair.parent, new_from_parent);
  const SegmentFit child2 = test_support::changeSegmentFrame(pair.child, new_from_child);
  const HingeJointFit fit = fitHingeFactorization(pair.parent_w, pair.parent, pair.child_w, pair.child);
  const HingeJointFit fit2 = fitHingeFactorization(pair.parent_w, parent2, pair.child_w, child2);
  // The factorization does not use the fits' poses for its answer, only the shapes to land
  // in their frames: noisy or not, it moves with the frames up to rounding. The sign rule
  // may flip the axis in the new frame, so compare directions without sign.
  const Eigen::Vector3d moved_axis = new_from_parent.linear() * fit.axis_in_parent;
  EXPECT_LT(std::min((fit2.axis_in_parent - moved_axis).norm(), (fit2.axis_in_parent + moved_axis).norm()), 1e-9);
  const Eigen::Vector3d moved_child_axis = new_from_child.linear() * fit.axis_in_child;
  EXPECT_LT((fit2.axis_in_child - (fit2.axis_in_parent.dot(moved_axis) > 0 ? 1 : -1) * moved_child_axis).norm(), 1e-9);
  EXPECT_LT((fit2.centre_in_parent - new_from_parent * fit.centre_in_parent).norm(), 1e-9);
  EXPECT_LT((fit2.centre_in_child - new_from_child * fit.centre_in_child).norm(), 1e-9);
  EXPECT_NEAR(fit2.rms_gap_m, fit.rms_gap_m, 1e-12);

  const auto exact = makePair(hingeSpec());
  const HingeJointFit sara = fitHingeSara(test_support::changeSegmentFrame(exact.parent, new_from_parent),
                                          test_support::changeSegmentFrame(exact.child, new_from_child));
  EXPECT_LT(std::min(angleBetween(sara.axis_in_parent, new_from_parent.linear() * exact.axis_in_parent),
                     angleBetween(-sara.axis_in_parent, new_from_parent.linear() * exact.axis_in_parent)),
            1e-9);
  EXPECT_LT(distanceToLine(sara.centre_in_parent, new_from_parent * exact.centre_in_parent,
                           new_from_parent.linear() * exact.axis_in_parent),
            1e-9);
}

TEST(FitHingeFactorization, TooLittleMotionOrTooFewMarkersThrows) {
  PairSpec spec = hingeSpec();
  spec.swing_deg = 3.0;  // range of motion about 6 deg < 10
  const auto small = makePair(spec);
  for (int method = 0; method < 2; ++method) {
    try {
      if (method == 0)
        fitHingeFactorization(small.parent_w, small.parent, small.child_w, small.child);
      else
        fitHingeSara(small.parent, small.child);
      ADD_FAILURE() << "no FitError";
    } catch (const FitError& e) {
      EXPECT_NE(std::string(e.what()).find("min_range_of_motion_deg"), std::string::npos) << e.what();
    }
  }
  spec = hingeSpec();
  spec.parent_markers = 2;
  const auto few = makePair(spec);
  try {
    fitHingeFactorization(few.parent_w, few.parent, few.child_w, few.child);
    ADD_FAILURE() << "no FitError";
  } catch (const FitError& e) {
    EXPECT_NE(std::string(e.what()).find("3 markers"), std::string::npos) << e.what();
  }
  const auto pair = makePair(hingeSpec());
  EXPECT_THROW(fitHingeFactorization(pair.parent_w.topRows(30), pair.parent, pair.child_w, pair.child),
               std::invalid_argument);
}

TEST(HingeAxisInWorld, MatchesTheTrueWorldAxis) {
  const auto pair = makePair(hingeSpec());
  const HingeJointFit fit = fitHingeSara(pair.parent, pair.child);
  for (int f : {0, 77, 299}) {
    Eigen::Vector3d point, axis;
    hingeAxisInWorld(fit, pair.parent, pair.child, f, &point, &axis);
    const Eigen::Vector3d true_axis = pair.parent_truth.rotation[f] * pair.axis_in_parent;
    EXPECT_LT(angleBetween(axis, true_axis), 1e-9);
    EXPECT_LT(distanceToLine(point, pair.parent_truth.rotation[f] * pair.centre_in_parent + pair.parent_truth.translation[f],
                             true_axis),
              1e-9);
  }
  EXPECT_THROW(hingeAxisInWorld(fit, pair.parent, pair.child, -1, nullptr, nullptr), std::invalid_argument);
}

}  // namespace
}  // namespace mocap::fitting
