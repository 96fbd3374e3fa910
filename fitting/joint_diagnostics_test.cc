#include "fitting/joint_diagnostics.h"

#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <Eigen/SVD>
#include <limits>
#include <string>

#include "fitting/articulated_test_support.h"

namespace mocap::fitting {
namespace {

using test_support::makePair;
using test_support::PairJoint;
using test_support::PairSpec;
using test_support::SyntheticPair;

SyntheticPair pairOf(PairJoint joint, double noise_m = 0.0) {
  PairSpec spec;
  spec.joint = joint;
  spec.noise_m = noise_m;
  spec.poses_from_markers = noise_m > 0;
  return makePair(spec);
}

JointDiagnosis diagnose(const SyntheticPair& pair, const JointDiagnosisOptions& options = {}) {
  return diagnoseJoint(pair.parent_w, pair.parent, pair.child_w, pair.child, options);
}

Eigen::VectorXd directSingularValues(const SyntheticPair& pair) {
  Eigen::MatrixXd w(pair.parent_w.rows(), pair.parent_w.cols() + pair.child_w.cols());
  w << pair.parent_w, pair.child_w;
  return Eigen::BDCSVD<Eigen::MatrixXd>(w).singularValues();
}

TEST(DiagnoseJoint, UnregisteredBallPairHasRankSevenAndFreePairEight) {
  const auto ball = pairOf(PairJoint::Ball);
  const auto free_pair = pairOf(PairJoint::Free);
  // Direct SVD of the raw [W_p W_c]: rounding only in s8; free pair: s8 = 0.012 of s1.
  const Eigen::VectorXd sb = directSingularValues(ball), sf = directSingularValues(free_pair);
  EXPECT_LT(sb(7), 1e-12 * sb(0));
  EXPECT_GT(sb(6), 1e-4 * sb(0));
  EXPECT_GT(sf(7), 1e-4 * sf(0));
  // The diagnosis' values, through the Gram matrix with |W v_i|, resolve the same gap
  // (measured s8 = 6e-15 of s1; square roots of Gram eigenvalues would stop near 1e-8).
  const JointDiagnosis db = diagnose(ball), df = diagnose(free_pair);
  ASSERT_EQ(db.pair_singular_values.size(), 9);
  EXPECT_LT(db.pair_singular_values(7), 1e-12 * db.pair_singular_values(0));
  EXPECT_GT(db.pair_singular_values(6), 1e-4 * db.pair_singular_values(0));
  EXPECT_GT(df.pair_singular_values(7), 1e-4 * df.pair_singular_values(0));
}

TEST(DiagnoseJoint, RegisteredHingePairHasRankFive) {
  const JointDiagnosis hinge = diagnose(pairOf(PairJoint::Hinge));
  const JointDiagnosis ball = diagnose(pairOf(PairJoint::Ball));
  ASSERT_EQ(hinge.registered_pair_singular_values.size(), 7);
  const Eigen::VectorXd& s = hinge.registered_pair_singular_values;
  EXPECT_LT(s(5), 1e-12 * s(0));
  EXPECT_GT(s(4), 1e-3 * s(0));  // the weakest real direction (measured 0.084 of s1)
  EXPECT_GT(ball.registered_pair_singular_values(5), 1e-3 * ball.registered_pair_singular_values(0));
}

TEST(DiagnoseJoint, NoiseFreeAnglesCountTheSharedDimensions) {
  const JointDiagnosis ball = diagnose(pairOf(PairJoint::Ball));
  const JointDiagnosis hinge = diagnose(pairOf(PairJoint::Hinge));
  const JointDiagnosis free_pair = diagnose(pairOf(PairJoint::Free));
  ASSERT_EQ(ball.principal_angles_deg.size(), 4);
  // acos of cosines formed through Gram matrices: ~1e-8 rad of rounding (measured <= 3e-3
  // deg over 288 pairs, 1e-5 deg typical).
  EXPECT_LT(ball.principal_angles_deg(0), 1e-2);
  EXPECT_GT(ball.principal_angles_deg(1), 15.0);
  EXPECT_LT(hinge.principal_angles_deg(1), 1e-2);
  EXPECT_GT(hinge.principal_angles_deg(2), 15.0);
  EXPECT_GT(free_pair.principal_angles_deg(0), 15.0);
  for (const JointDiagnosis* d : {&ball, &hinge, &free_pair})
    for (int i = 1; i < 4; ++i) EXPECT_LE(d->principal_angles_deg(i - 1), d->principal_angles_deg(i));
  EXPECT_EQ(ball.suggested, SuggestedJoint::Ball);
  EXPECT_EQ(hinge.suggested, SuggestedJoint::Hinge);
  EXPECT_EQ(free_pair.suggested, SuggestedJoint::Free);
}

TEST(DiagnoseJoint, SuggestsBallHingeFreeAtHalfMillimetreNoise) {
  const JointDiagnosis ball = diagnose(pairOf(PairJoint::Ball, 0.5e-3));
  const JointDiagnosis hinge = diagnose(pairOf(PairJoint::Hinge, 0.5e-3));
  const JointDiagnosis free_pair = diagnose(pairOf(PairJoint::Free, 0.5e-3));
  EXPECT_EQ(ball.suggested, SuggestedJoint::Ball) << ball.reason;
  EXPECT_EQ(hinge.suggested, SuggestedJoint::Hinge) << hinge.reason;
  EXPECT_EQ(free_pair.suggested, SuggestedJoint::Free) << free_pair.reason;
  EXPECT_EQ(ball.reason.rfind("ball: 1 of 4 principal angles under 12 deg", 0), 0u) << ball.reason;
  EXPECT_EQ(hinge.reason.rfind("hinge: 2 of 4", 0), 0u) << hinge.reason;
  EXPECT_EQ(free_pair.reason.rfind("free: 0 of 4", 0), 0u) << free_pair.reason;
  // Noise lifts the shared angles off zero (0.3-1.4 deg median at 0.5 mm, see the options).
  EXPECT_GT(ball.principal_angles_deg(0), 0.01);
  EXPECT_LT(ball.principal_angles_deg(0), 3.0);
}

TEST(DiagnoseJoint, DoesNotDependOnTheWorldFrame) {
  auto pair = pairOf(PairJoint::Hinge, 0.5e-3);
  const JointDiagnosis before = diagnose(pair);
  const Eigen::Matrix3d r = Eigen::AngleAxisd(1.1, Eigen::Vector3d(1, 1, 0).normalized()).toRotationMatrix();
  const Eigen::Vector3d t(40.0, -25.0, 3.0);  // far from the origin: a common translation
  for (MarkerMatrix* w : {&pair.parent_w, &pair.child_w})
    for (Eigen::Index f = 0; f < w->rows() / 3; ++f)
      w->middleRows(3 * f, 3) = (r * w->middleRows(3 * f, 3)).colwise() + t;
  const JointDiagnosis after = diagnose(pair);
  // Rounding of coordinates 50x larger: ~1e-6 deg.
  EXPECT_LT((after.principal_angles_deg - before.principal_angles_deg).cwiseAbs().maxCoeff(), 1e-4);
  EXPECT_EQ(after.suggested, SuggestedJoint::Hinge);
}

TEST(DiagnoseJoint, SkipsFramesWithMissingMarkers) {
  auto pair = pairOf(PairJoint::Ball);
  const double nan = std::numeric_limits<double>::quiet_NaN();
  int expected = 300;
  for (int f = 3; f < 300; f += 10, --expected) pair.child_w(3 * f + 2, 4) = nan;
  const JointDiagnosis d = diagnose(pair);
  EXPECT_EQ(d.frames_used, expected);
  EXPECT_LT(d.principal_angles_deg(0), 1e-2);
  EXPECT_LT(d.pair_singular_values(7), 1e-12 * d.pair_singular_values(0));
}

TEST(DiagnoseJoint, TooLittleRelativeMotionIsNotDetermined) {
  PairSpec spec;
  spec.joint = PairJoint::Hinge;
  spec.swing_deg = 2.0;  // range of motion 4 deg
  const JointDiagnosis d = diagnose(makePair(spec));
  EXPECT_LT(d.range_of_motion_deg, 10.0);
  EXPECT_EQ(d.suggested, SuggestedJoint::Free);
  EXPECT_EQ(d.reason.rfind("not determined", 0), 0u) << d.reason;
}

TEST(DiagnoseJoint, CoplanarOrTooFewMarkersThrow) {
  auto pair = pairOf(PairJoint::Ball);
  // Flatten the parent's markers onto its z = 0.01 plane (noise-free): its block has rank 3.
  pair.parent.shape_in_segment.row(2).setConstant(0.01);
  for (int f = 0; f < 300; ++f)
    pair.parent_w.middleRows(3 * f, 3) =
        (pair.parent_truth.rotation[f] * pair.parent.shape_in_segment).colwise() + pair.parent_truth.translation[f];
  try {
    diagnose(pair);
    ADD_FAILURE() << "no FitError";
  } catch (const FitError& e) {
    EXPECT_NE(std::string(e.what()).find("parent markers do not span 3D"), std::string::npos) << e.what();
  }
  PairSpec spec;
  spec.child_markers = 3;
  const auto few = makePair(spec);
  EXPECT_THROW(diagnose(few), FitError);
  JointDiagnosisOptions options;
  options.shared_angle_deg = 0.0;
  std::string error;
  EXPECT_FALSE(options.IsValid(&error));
  EXPECT_NE(error.find("shared_angle_deg"), std::string::npos);
  EXPECT_THROW(diagnose(pairOf(PairJoint::Ball), options), std::invalid_argument);
}

TEST(SingularValuesViaGram, ResolvesTheRankGap) {
  // A = U diag(1, 1e-2, 1e-4, 0) V^T, 200 x 4.
  const Eigen::MatrixXd u = Eigen::MatrixXd::Random(200, 4).householderQr().householderQ() * Eigen::MatrixXd::Identity(200, 4);
  const Eigen::Matrix4d v = Eigen::Matrix4d::Random().householderQr().householderQ();
  const Eigen::Vector4d s(1.0, 1e-2, 1e-4, 0.0);
  const Eigen::MatrixXd a = u * s.asDiagonal() * v.transpose();
  const Eigen::VectorXd got = singularValuesViaGram(a, 4);
  EXPECT_NEAR(got(0), 1.0, 1e-12);
  EXPECT_NEAR(got(1), 1e-2, 1e-13);
  EXPECT_NEAR(got(2), 1e-4, 1e-13);
  // The square root of the 4th Gram eigenvalue would read ~1e-8 (sqrt(eps) s1); |a v_4| is
  // bounded by eps s1^2 / s3 ~ 1e-12.
  EXPECT_LT(got(3), 1e-11);
  EXPECT_EQ(singularValuesViaGram(a, 2).size(), 2);
}

}  // namespace
}  // namespace mocap::fitting
