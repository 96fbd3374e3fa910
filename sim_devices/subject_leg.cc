// "leg": pelvis and right leg of a subject jogging round a circle (subject.h).
#include <algorithm>
#include <cmath>
#include <limits>

#include "sim_devices/subject_kinematics.h"

namespace mocap::sim {
namespace {

using detail::kDeg;
using detail::kTwoPi;

constexpr double kThighLength = 0.42;
constexpr double kShankLength = 0.42;
constexpr double kFootLength = 0.20;
constexpr double kFootRadius = 0.04;
constexpr double kPathRadius = 0.9;     // m, about the volume centre
constexpr double kStrideLength = 1.43;  // m per gait cycle: ~2 m/s at 1.4 strides/s
constexpr double kStrideRate = 1.4;     // Hz (step cadence 2.8 Hz)

// Running gait key points, phase 0 = right foot strike, toe-off near 0.38 (after
// published running kinematics, e.g. Novacheck 1998, "The biomechanics of running",
// read off its mean curves by eye: plausible shapes, not data).
const detail::PeriodicCurve& hipFlexion() {
  static const detail::PeriodicCurve c({{0.00, 38}, {0.20, 28}, {0.38, -8}, {0.85, 45}});
  return c;
}
const detail::PeriodicCurve& hipAbduction() {
  static const detail::PeriodicCurve c({{0.00, -2}, {0.18, -6}, {0.45, 2}, {0.75, 6}});
  return c;
}
const detail::PeriodicCurve& hipRotation() {
  static const detail::PeriodicCurve c({{0.05, 6}, {0.55, -6}});
  return c;
}
const detail::PeriodicCurve& kneeFlexion() {
  static const detail::PeriodicCurve c(
      {{0.00, 18}, {0.16, 40}, {0.38, 20}, {0.72, 100}, {0.94, 5}});
  return c;
}
const detail::PeriodicCurve& ankleDorsiflexion() {
  static const detail::PeriodicCurve c({{0.00, 0}, {0.20, 20}, {0.42, -18}, {0.72, 8}});
  return c;
}
const detail::PeriodicCurve& ankleAdduction() {
  static const detail::PeriodicCurve c({{0.10, -4}, {0.45, 4}, {0.80, 0}});
  return c;
}
const detail::PeriodicCurve& ankleInversion() {
  static const detail::PeriodicCurve c({{0.10, 6}, {0.40, -6}, {0.75, 2}});
  return c;
}

// A gait curve in degrees whose excursion about its mid-range breathes slowly by +-5%.
struct ModulatedCurve {
  const detail::PeriodicCurve* curve = nullptr;
  double frequency_hz = 0, phase = 0;  // frequency 0: the nominal curve
  double operator()(double gait_phase, double t) const {
    const double mid = 0.5 * (curve->minValue() + curve->maxValue());
    const double gain = 1.0 + 0.05 * std::sin(kTwoPi * frequency_hz * t + phase);
    return (mid + ((*curve)(gait_phase)-mid) * gain) * kDeg;
  }
};

// Pelvis orientation relative to its heading: rotation with the stride, anterior tilt
// 8 +- 2 deg, obliquity +-4 deg.
Eigen::Matrix3d pelvisSway(double gait_phase, double heading) {
  const double g = kTwoPi * gait_phase;
  return detail::rotZ(heading + 6.0 * kDeg * std::sin(g)) *
         detail::rotY((8.0 + 2.0 * std::sin(2.0 * g)) * kDeg) *
         detail::rotX(4.0 * kDeg * std::cos(g));
}

// Joint angles at a gait phase (see the curve comments for the signs).
std::vector<Eigen::Vector3d> legAngles(const ModulatedCurve (&c)[7], double phase, double t) {
  // Hip: flexion swings the thigh forward (negative about x), abduction moves it to
  // the right (negative about y for a right leg), then axial rotation.
  // Knee flexion swings the shank backward: positive about the (near-x) axis.
  // Ankle: dorsiflexion lifts the toe (negative about x), then adduction about the
  // instep axis and inversion about the foot's long axis.
  return {Eigen::Vector3d(-c[0](phase, t), -c[1](phase, t), c[2](phase, t)),
          Eigen::Vector3d(c[3](phase, t), 0.0, 0.0),
          Eigen::Vector3d(-c[4](phase, t), c[5](phase, t), c[6](phase, t))};
}

const ModulatedCurve (&nominalCurves())[7] {
  static const ModulatedCurve c[7] = {{&hipFlexion()},        {&hipAbduction()},   {&hipRotation()},
                                {&kneeFlexion()},       {&ankleDorsiflexion()},
                                {&ankleAdduction()},    {&ankleInversion()}};
  return c;
}

// Height of the pelvis origin above the lower foot, per gait phase: the right foot's
// lowest point computed, the left one taken as the right half a cycle later. Keeping
// the lower foot on the floor gives the pelvis its bounce (and a jog without a long
// flight phase).
class SupportHeight {
 public:
  static constexpr int kSamples = 400;
  explicit SupportHeight(const detail::BodyModel& body) : height_(kSamples) {
    std::vector<double> below(kSamples);  // lowest right-foot point below the pelvis
    for (int i = 0; i < kSamples; ++i) {
      const double phase = static_cast<double>(i) / kSamples;
      detail::Posture p;
      p.world_from_root.linear() = pelvisSway(phase, 0.0);
      p.angles = legAngles(nominalCurves(), phase, 0.0);
      const Eigen::Isometry3d world_from_foot = detail::forwardKinematics(body, p)[3];
      const double za = (world_from_foot * body.segments[3].capsule_a_in_segment).z();
      const double zb = (world_from_foot * body.segments[3].capsule_b_in_segment).z();
      below[i] = kFootRadius - std::min(za, zb);
    }
    for (int i = 0; i < kSamples; ++i)
      height_[i] = std::max(below[i], below[(i + kSamples / 2) % kSamples]);
  }
  double operator()(double phase) const {
    const double x = (phase - std::floor(phase)) * kSamples;
    const int i = static_cast<int>(x) % kSamples;
    const double f = x - std::floor(x);
    return (1.0 - f) * height_[i] + f * height_[(i + 1) % kSamples];
  }

 private:
  std::vector<double> height_;
};

class LegMotion final : public detail::Motion {
 public:
  LegMotion(std::uint64_t seed, const SupportHeight& support, double lift_m)
      : support_(support), lift_(lift_m) {
    detail::DrawSequence draws(seed, 0x4c454701ULL);
    stride_rate_ = kStrideRate * draws.uniform(0.97, 1.03);
    gait_phase0_ = draws.uniform(0.0, 1.0);
    gait_jitter_phase_ = draws.uniform(0.0, kTwoPi);
    path_angle0_ = draws.uniform(0.0, kTwoPi);
    for (int i = 0; i < 7; ++i)
      curves_[i] = {nominalCurves()[i].curve, draws.uniform(0.08, 0.2),
                    draws.uniform(0.0, kTwoPi)};
  }

  detail::Posture at(double t) const override {
    // The gait phase drifts by +-2% of a cycle: steps are not metronomic.
    const double phase = stride_rate_ * t + gait_phase0_ +
                         0.02 * std::sin(kTwoPi * 0.21 * t + gait_jitter_phase_);
    const double path_angle = path_angle0_ + kStrideLength * stride_rate_ * t / kPathRadius;
    const double heading = path_angle + 0.5 * detail::kPi;  // counter-clockwise
    detail::Posture p;
    p.world_from_root.translation() =
        Eigen::Vector3d(kPathRadius * std::cos(path_angle), kPathRadius * std::sin(path_angle),
                        support_(phase) + lift_);
    p.world_from_root.linear() = pelvisSway(phase, heading);
    p.angles = legAngles(curves_, phase, t);
    return p;
  }

 private:
  SupportHeight support_;
  double lift_;
  double stride_rate_, gait_phase0_, gait_jitter_phase_, path_angle0_;
  ModulatedCurve curves_[7];
};

detail::BodyModel legBody() {
  detail::BodyModel body;
  body.name = "leg";
  body.soft_tissue = true;

  detail::SegmentModel pelvis;
  pelvis.description.name = "pelvis";
  pelvis.description.length_m = 0.18;
  pelvis.description.capsule_radius_m = 0.13;
  pelvis.has_capsule = true;
  pelvis.capsule_a_in_segment = Eigen::Vector3d(0, -0.09, 0.06);
  pelvis.capsule_b_in_segment = Eigen::Vector3d(0, 0.09, 0.06);
  // Angles from forward towards down (axis y cross x = -z): from back-down 20 deg over
  // the top to front-down 20 deg; lower, the thigh sweeps past.
  pelvis.skin = {0.0, 0.18, 160.0 * kDeg, 380.0 * kDeg, Eigen::Vector3d::UnitX()};
  pelvis.label_prefix = "PV";
  body.segments.push_back(pelvis);
  // Thigh and shank: not posterior near the knee (they meet in deep flexion); the
  // thigh's top stays clear of the pelvis.
  body.segments.push_back(
      detail::limbSegment("thigh", 0, kThighLength, 0.08, 0.12, 0.34, -40, 220, "TG"));
  body.segments.push_back(
      detail::limbSegment("shank", 1, kShankLength, 0.05, 0.10, 0.36, -40, 220, "SK"));
  // Foot: instep and sides, not the sole (+y is the instep), clear of the ankle.
  body.segments.push_back(
      detail::limbSegment("foot", 2, kFootLength, kFootRadius, 0.05, 0.195, -20, 200, "FT"));

  detail::JointModel hip;
  hip.name = "hip";
  hip.param = detail::JointParam::CardanXYZ;
  hip.parent = 0;
  hip.child = 1;
  hip.centre_in_parent = Eigen::Vector3d(0, -0.09, 0);
  hip.parent_from_child_neutral = detail::limbNeutral();
  body.joints.push_back(hip);

  detail::JointModel knee;
  knee.name = "knee";
  knee.param = detail::JointParam::Hinge;
  knee.parent = 1;
  knee.child = 2;
  knee.centre_in_parent = Eigen::Vector3d(0, 0, kThighLength);
  knee.parent_from_child_neutral = detail::rotY(3.0 * kDeg);
  knee.axis_in_child = Eigen::Vector3d(1.0, -0.03, 0.06).normalized();
  body.joints.push_back(knee);

  detail::JointModel ankle;
  ankle.name = "ankle";
  ankle.param = detail::JointParam::CardanXYZ;
  ankle.parent = 2;
  ankle.child = 3;
  ankle.centre_in_parent = Eigen::Vector3d(0, 0, kShankLength);
  // Neutral foot: toe forward and 11.5 deg down (ankle 8 cm above a 4 cm-radius sole).
  ankle.parent_from_child_neutral = detail::rotX(-78.5 * kDeg);
  body.joints.push_back(ankle);

  return body;
}

}  // namespace

std::unique_ptr<Subject> makeLeg(const SubjectOptions& options) {
  detail::validateOrThrow(options);
  detail::BodyModel body = legBody();
  const SupportHeight support(body);
  // Sites no posture buries, judged on a few fixed seeds' motion so that the layout
  // does not depend on options.seed.
  std::vector<detail::Posture> probes;
  for (std::uint64_t seed = 1; seed <= 5; ++seed) {
    const LegMotion motion(seed, support, 0.0);
    for (int i = 0; i < 300; ++i) probes.push_back(motion.at(0.05 * i));
  }
  detail::addMarkerLayouts(body, options.dense ? 15 : 4, options, probes);
  // The slow modulation of the gait curves moves the foot a little off the nominal
  // support; lift the whole motion so the lowest point over the window touches the floor.
  const LegMotion unlifted(options.seed, support, 0.0);
  double lowest = std::numeric_limits<double>::infinity();
  for (double t : detail::windowSamples(options.duration_hint_s)) {
    const Eigen::Isometry3d world_from_foot =
        detail::forwardKinematics(body, unlifted.at(t))[3];
    const double a = (world_from_foot * body.segments[3].capsule_a_in_segment).z();
    const double b = (world_from_foot * body.segments[3].capsule_b_in_segment).z();
    lowest = std::min(lowest, std::min(a, b) - kFootRadius);
  }
  return detail::makeKinematicSubject(
      std::move(body), std::make_unique<LegMotion>(options.seed, support, -lowest), options);
}

}  // namespace mocap::sim
