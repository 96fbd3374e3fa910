#include "fitting/ball_joint.h"

#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <cmath>
#include <string>

#include "fitting/articulated_test_support.h"

namespace mocap::fitting {
namespace {

using test_support::makePair;
using test_support::PairJoint;
using test_support::PairSpec;

constexpr double kPi = 3.14159265358979323846;

std::string fitErrorMessage(const SegmentFit& parent, const SegmentFit& child, BallSolver solver,
                            const JointFitOptions& options = {}) {
  try {
    fitBallJoint(parent, child, solver, options);
  } catch (const FitError& e) {
    return e.what();
  }
  return "";
}

TEST(FitBallJoint, TlsAndScoreRecoverTheCentreNoiseFree) {
  const auto pair = makePair(PairSpec{});
  const BallJointFit tls = fitBallJoint(pair.parent, pair.child, BallSolver::TotalLeastSquares);
  const BallJointFit score = fitBallJoint(pair.parent, pair.child, BallSolver::Score);
  // Exact data: only rounding in the 7x7 normal matrix remains (measured 3e-15 m TLS, 3e-16 m SCoRE).
  EXPECT_LT((tls.centre_in_parent - pair.centre_in_parent).norm(), 1e-9);
  EXPECT_LT((tls.centre_in_child - pair.centre_in_child).norm(), 1e-9);
  EXPECT_LT((score.centre_in_parent - pair.centre_in_parent).norm(), 1e-9);
  EXPECT_LT((score.centre_in_child - pair.centre_in_child).norm(), 1e-9);
  EXPECT_LT((tls.centre_in_parent - score.centre_in_parent).norm(), 1e-9);
  EXPECT_LT(tls.rms_gap_m, 1e-9);
  EXPECT_LT(score.rms_gap_m, 1e-9);
  EXPECT_EQ(tls.frames_used, 300);
  ASSERT_EQ(tls.singular_values.size(), 7);
  ASSERT_EQ(score.singular_values.size(), 6);
  // The TLS system has a null vector: s7 is rounding (through the normal matrix, ~1e-8 of s1).
  EXPECT_LT(tls.singular_values(6), 1e-6 * tls.singular_values(0));
  EXPECT_GT(tls.singular_values(5), 0.02 * tls.singular_values(0));  // measured 0.045: the off-axis swing
  EXPECT_GE(tls.singular_values(0), tls.singular_values(1));
}

TEST(FitBallJoint, BothSolversWithinAMillimetreAtHalfMillimetreNoise) {
  PairSpec spec;
  spec.noise_m = 0.5e-3;
  spec.poses_from_markers = true;
  for (int markers : {4, 6}) {
    spec.parent_markers = spec.child_markers = markers;
    const auto pair = makePair(spec);
    for (BallSolver solver : {BallSolver::TotalLeastSquares, BallSolver::Score}) {
      const BallJointFit fit = fitBallJoint(pair.parent, pair.child, solver);
      // Measured (parent frame) 0.23 / 0.24 mm (TLS / SCoRE, 4 markers), 0.16 / 0.16 mm (6);
      // Ehrig 2006 reports most methods within 3 mm at 1 mm noise; 1 mm is the brief's bound.
      EXPECT_LT((fit.centre_in_parent - pair.centre_in_parent).norm(), 1e-3) << markers;
      EXPECT_LT((fit.centre_in_child - pair.centre_in_child).norm(), 1e-3) << markers;
      // The gap is the poses' noise at the joint, about 0.2 m from the markers: mm, not 0.
      EXPECT_GT(fit.rms_gap_m, 1e-4);
      EXPECT_LT(fit.rms_gap_m, 5e-3);
    }
  }
}

TEST(FitBallJoint, PlanarMotionThrowsNamingTheCause) {
  PairSpec spec;
  spec.joint = PairJoint::Hinge;
  for (double noise : {0.0, 0.5e-3, 2e-3}) {
    spec.noise_m = noise;
    spec.poses_from_markers = noise > 0;
    spec.parent_markers = spec.child_markers = 4;  // the most noise: 3.7 deg apparent off-axis rotation at 2 mm
    const auto pair = makePair(spec);
    for (BallSolver solver : {BallSolver::TotalLeastSquares, BallSolver::Score}) {
      const std::string message = fitErrorMessage(pair.parent, pair.child, solver);
      EXPECT_NE(message.find("one axis"), std::string::npos) << noise << ": " << message;
      EXPECT_NE(message.find("fit it as a hinge or move the joint in more than one plane"), std::string::npos);
    }
  }
}

TEST(FitBallJoint, TooLittleRangeOfMotionThrows) {
  PairSpec spec;
  spec.swing_deg = 3.0;
  spec.off_axis_deg = 2.0;  // range of motion about 7 deg < 10
  const auto pair = makePair(spec);
  const std::string message = fitErrorMessage(pair.parent, pair.child, BallSolver::Score);
  EXPECT_NE(message.find("min_range_of_motion_deg"), std::string::npos) << message;
  JointFitOptions options;
  options.min_range_of_motion_deg = 5.0;  // then the noise-free data determine it,
  options.min_off_axis_deg = 1.0;         // off-axis RMS 1.9 deg
  const BallJointFit fit = fitBallJoint(pair.parent, pair.child, BallSolver::Score, options);
  EXPECT_LT((fit.centre_in_parent - pair.centre_in_parent).norm(), 1e-8);
}

TEST(FitBallJoint, FewerThanTenCommonFramesThrows) {
  PairSpec spec;
  spec.frames = 40;
  auto pair = makePair(spec);
  for (int f = 0; f < 20; ++f) pair.parent.motion.valid[f] = 0;
  for (int f = 29; f < 40; ++f) pair.child.motion.valid[f] = 0;  // 9 common frames left
  const std::string message = fitErrorMessage(pair.parent, pair.child, BallSolver::TotalLeastSquares);
  EXPECT_NE(message.find("9 frames"), std::string::npos) << message;
}

TEST(FitBallJoint, SkipsAndCountsFramesInvalidInEitherSegment) {
  auto pair = makePair(PairSpec{});
  int expected = 0;
  for (int f = 0; f < 300; ++f) {
    const bool parent_ok = f % 7 != 3, child_ok = f % 11 != 5;
    // Garbage poses on invalid frames: any use of them would break the exact answer.
    if (!parent_ok) {
      pair.parent.motion.valid[f] = 0;
      pair.parent.motion.translation[f] = Eigen::Vector3d(9, 9, 9);
    }
    if (!child_ok) {
      pair.child.motion.valid[f] = 0;
      pair.child.motion.rotation[f] = Eigen::Matrix3d::Zero();
    }
    expected += parent_ok && child_ok;
  }
  for (BallSolver solver : {BallSolver::TotalLeastSquares, BallSolver::Score}) {
    const BallJointFit fit = fitBallJoint(pair.parent, pair.child, solver);
    EXPECT_EQ(fit.frames_used, expected);
    EXPECT_LT((fit.centre_in_parent - pair.centre_in_parent).norm(), 1e-9);
    EXPECT_LT(fit.rms_gap_m, 1e-9);
  }
}

TEST(FitBallJoint, ResultFollowsSegmentFrameChanges) {
  PairSpec spec;
  spec.noise_m = 0.5e-3;
  spec.poses_from_markers = true;
  const auto pair = makePair(spec);
  Eigen::Isometry3d new_from_parent = Eigen::Isometry3d::Identity();
  new_from_parent.linear() = Eigen::AngleAxisd(0.7, Eigen::Vector3d(1, 2, 3).normalized()).toRotationMatrix();
  new_from_parent.translation() = Eigen::Vector3d(0.3, -0.1, 0.05);
  Eigen::Isometry3d new_from_child = Eigen::Isometry3d::Identity();
  new_from_child.linear() = Eigen::AngleAxisd(-1.9, Eigen::Vector3d(-2, 1, 0.5).normalized()).toRotationMatrix();
  new_from_child.translation() = Eigen::Vector3d(-0.02, 0.4, 0.2);
  const SegmentFit parent2 = test_support::changeSegmentFrame(pair.parent, new_from_parent);
  const SegmentFit child2 = test_support::changeSegmentFrame(pair.child, new_from_child);

  // SCoRE minimises the gap in metres, which does not depend on the segment frames: the
  // answer moves with them exactly, noise or not (rounding only).
  const BallJointFit score = fitBallJoint(pair.parent, pair.child, BallSolver::Score);
  const BallJointFit score2 = fitBallJoint(parent2, child2, BallSolver::Score);
  EXPECT_LT((score2.centre_in_parent - new_from_parent * score.centre_in_parent).norm(), 1e-9);
  EXPECT_LT((score2.centre_in_child - new_from_child * score.centre_in_child).norm(), 1e-9);
  EXPECT_NEAR(score2.rms_gap_m, score.rms_gap_m, 1e-12);

  // TLS normalises |[d_p; d_c; L]|, which does depend on the frame origins: exact only on
  // exact data.
  const auto exact = makePair(PairSpec{});
  const SegmentFit exact_parent2 = test_support::changeSegmentFrame(exact.parent, new_from_parent);
  const SegmentFit exact_child2 = test_support::changeSegmentFrame(exact.child, new_from_child);
  const BallJointFit tls2 = fitBallJoint(exact_parent2, exact_child2, BallSolver::TotalLeastSquares);
  EXPECT_LT((tls2.centre_in_parent - new_from_parent * exact.centre_in_parent).norm(), 1e-9);
  EXPECT_LT((tls2.centre_in_child - new_from_child * exact.centre_in_child).norm(), 1e-9);
}

TEST(FitBallJoint, InvalidOptionsAndMismatchedFitsThrowInvalidArgument) {
  const auto pair = makePair(PairSpec{});
  JointFitOptions options;
  options.length_scale_m = -1.0;
  std::string error;
  EXPECT_FALSE(options.IsValid(&error));
  EXPECT_NE(error.find("length_scale_m"), std::string::npos);
  EXPECT_THROW(fitBallJoint(pair.parent, pair.child, BallSolver::Score, options), std::invalid_argument);
  options = JointFitOptions{};
  options.min_singular_ratio = 0.5;
  EXPECT_FALSE(options.IsValid(&error));
  EXPECT_NE(error.find("min_singular_ratio"), std::string::npos);
  EXPECT_TRUE(JointFitOptions{}.IsValid(&error));

  SegmentFit shorter = pair.child;
  shorter.motion.resize(299);
  EXPECT_THROW(fitBallJoint(pair.parent, shorter, BallSolver::Score), std::invalid_argument);
}

TEST(BallCentreInWorld, MidpointOfBothPredictionsAndTheirGap) {
  auto pair = makePair(PairSpec{});
  const BallJointFit fit = fitBallJoint(pair.parent, pair.child, BallSolver::TotalLeastSquares);
  for (int f : {0, 123, 299}) {
    const Eigen::Vector3d truth =
        pair.parent_truth.rotation[f] * pair.centre_in_parent + pair.parent_truth.translation[f];
    double gap = -1;
    EXPECT_LT((ballCentreInWorld(fit, pair.parent, pair.child, f, &gap) - truth).norm(), 1e-9);
    EXPECT_LT(gap, 1e-9);
  }
  // A child pose moved by 4 mm: the midpoint moves 2 mm, the gap reads 4 mm.
  pair.child.motion.translation[10] += Eigen::Vector3d(0, 0.004, 0);
  double gap = 0;
  const Eigen::Vector3d centre = ballCentreInWorld(fit, pair.parent, pair.child, 10, &gap);
  const Eigen::Vector3d truth = pair.parent_truth.rotation[10] * pair.centre_in_parent + pair.parent_truth.translation[10];
  EXPECT_NEAR(gap, 0.004, 1e-9);
  EXPECT_LT((centre - truth - Eigen::Vector3d(0, 0.002, 0)).norm(), 1e-9);
  pair.parent.motion.valid[20] = 0;
  EXPECT_THROW(ballCentreInWorld(fit, pair.parent, pair.child, 20), std::invalid_argument);
  EXPECT_THROW(ballCentreInWorld(fit, pair.parent, pair.child, 300), std::invalid_argument);
}

// Relative rotation angle A sin(2 pi k f / F) about a fixed axis over whole cycles: the
// chordal mean is the identity, so the 95th percentile of |A sin| is A sin(0.95 pi / 2).
SegmentFit swingingChild(const SegmentFit& parent, double amplitude_deg, int frames) {
  SegmentFit child = parent;
  const Eigen::Vector3d axis = Eigen::Vector3d(0.3, -1, 0.2).normalized();
  for (int f = 0; f < frames; ++f) {
    const double angle = amplitude_deg * kPi / 180 * std::sin(2 * kPi * 3 * f / frames);
    child.motion.rotation[f] = parent.motion.rotation[f] * Eigen::AngleAxisd(angle, axis).toRotationMatrix();
  }
  return child;
}

TEST(RelativeRangeOfMotionDeg, SwingOfPlusMinusAGivesTwoA) {
  const auto pair = makePair(PairSpec{});
  const SegmentFit child = swingingChild(pair.parent, 30.0, 300);
  // Expected 60 sin(0.95 pi / 2) = 59.81 deg; the 300-sample grid (phase steps of 0.063 rad,
  // where |sin| has slope 0.08) resolves the percentile to about 0.3 deg.
  EXPECT_NEAR(relativeRangeOfMotionDeg(pair.parent, child), 60.0 * std::sin(0.95 * kPi / 2), 0.3);
  EXPECT_LT(relativeRangeOfMotionDeg(pair.parent, pair.parent), 1e-9);
}

TEST(RelativeRangeOfMotionDeg, IgnoresAFewOutlierFrames) {
  const auto pair = makePair(PairSpec{});
  SegmentFit child = swingingChild(pair.parent, 30.0, 300);
  const double clean = relativeRangeOfMotionDeg(pair.parent, child);
  // 2 % of frames with a wild pose (a mislabelled marker): the maximum would read ~300 deg.
  for (int f = 5; f < 300; f += 50)
    child.motion.rotation[f] = pair.parent.motion.rotation[f] * Eigen::AngleAxisd(2.6, Eigen::Vector3d::UnitX()).toRotationMatrix();
  EXPECT_NEAR(relativeRangeOfMotionDeg(pair.parent, child), clean, 1.0);
  child.motion.valid.assign(300, 0);
  EXPECT_DOUBLE_EQ(relativeRangeOfMotionDeg(pair.parent, child), 0.0);
}

}  // namespace
}  // namespace mocap::fitting
