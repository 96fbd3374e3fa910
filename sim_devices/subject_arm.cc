// "arm": thorax, right upper arm and forearm of a standing subject (subject.h).
#include "sim_devices/subject_kinematics.h"

namespace mocap::sim {
namespace {

using detail::kDeg;

constexpr double kUpperArmLength = 0.30;
constexpr double kForearmLength = 0.27;

class ArmMotion final : public detail::Motion {
 public:
  explicit ArmMotion(std::uint64_t seed) {
    detail::DrawSequence draws(seed, 0x4a524d01ULL);
    sway_x_ = detail::makeWobble(draws, 0.09);
    sway_y_ = detail::makeWobble(draws, 0.07);
    sway_z_ = detail::makeWobble(draws, 0.20);
    yaw_ = detail::makeWobble(draws, 0.06);
    pitch_ = detail::makeWobble(draws, 0.08);
    roll_ = detail::makeWobble(draws, 0.10);
    plane_ = detail::makeSweep(draws, 0.0, 90.0 * kDeg, 0.11);
    elevation_ = detail::makeSweep(draws, 15.0 * kDeg, 100.0 * kDeg, 0.17);
    rotation_ = detail::makeSweep(draws, -20.0 * kDeg, 45.0 * kDeg, 0.23);
    elbow_ = detail::makeSweep(draws, 10.0 * kDeg, 125.0 * kDeg, 0.29);
  }

  detail::Posture at(double t) const override {
    detail::Posture p;
    p.world_from_root.translation() =
        Eigen::Vector3d(0.03 * sway_x_(t), 0.03 * sway_y_(t), 1.0 + 0.01 * sway_z_(t));
    p.world_from_root.linear() = detail::rotZ(15.0 * kDeg * yaw_(t)) *
                                 detail::rotY((3.0 + 5.0 * pitch_(t)) * kDeg) *
                                 detail::rotX(4.0 * kDeg * roll_(t));
    // Shoulder: plane of elevation (0 flexion .. 90 deg abduction), elevation (a
    // negative x rotation swings the arm forward), axial rotation.
    p.angles.push_back(Eigen::Vector3d(plane_(t), -elevation_(t), rotation_(t)));
    // Elbow flexion brings the forearm forward: negative about the (near-x) axis.
    p.angles.push_back(Eigen::Vector3d(-elbow_(t), 0.0, 0.0));
    return p;
  }

 private:
  detail::WobbleSignal sway_x_, sway_y_, sway_z_, yaw_, pitch_, roll_;
  detail::SweepSignal plane_, elevation_, rotation_, elbow_;
};

}  // namespace

std::unique_ptr<Subject> makeArm(const SubjectOptions& options) {
  detail::validateOrThrow(options);
  detail::BodyModel body;
  body.name = "arm";
  body.soft_tissue = true;

  detail::SegmentModel thorax;
  thorax.description.name = "thorax";
  thorax.description.length_m = 0.40;
  thorax.description.capsule_radius_m = 0.15;
  thorax.has_capsule = true;
  thorax.capsule_b_in_segment = Eigen::Vector3d(0, 0, 0.40);
  // Front, back and left: the right side is where the upper arm hangs.
  thorax.skin = {0.08, 0.38, -50.0 * kDeg, 230.0 * kDeg, Eigen::Vector3d::UnitX()};
  thorax.label_prefix = "TH";
  body.segments.push_back(thorax);
  // Upper arm: not on the medial side (+x), which touches the thorax near the shoulder.
  body.segments.push_back(
      detail::limbSegment("upper_arm", 0, kUpperArmLength, 0.05, 0.09, 0.27, 70, 290, "UA"));
  // Forearm: not on the anterior side, which meets the upper arm in deep flexion.
  body.segments.push_back(
      detail::limbSegment("forearm", 1, kForearmLength, 0.04, 0.09, 0.25, 135, 405, "FA"));

  detail::JointModel shoulder;
  shoulder.name = "shoulder";
  shoulder.param = detail::JointParam::GlobeZXZ;
  shoulder.parent = 0;
  shoulder.child = 1;
  shoulder.centre_in_parent = Eigen::Vector3d(0, -0.20, 0.40);
  shoulder.parent_from_child_neutral = detail::limbNeutral();
  body.joints.push_back(shoulder);

  detail::JointModel elbow;
  elbow.name = "elbow";
  elbow.param = detail::JointParam::Hinge;
  elbow.parent = 1;
  elbow.child = 2;
  elbow.centre_in_parent = Eigen::Vector3d(0, 0, kUpperArmLength);
  // Carrying angle: the extended forearm points 8 deg laterally and the flexion axis
  // is tilted off the frame axes.
  elbow.parent_from_child_neutral = detail::rotY(-8.0 * kDeg);
  elbow.axis_in_child = Eigen::Vector3d(1.0, 0.04, 0.10).normalized();
  body.joints.push_back(elbow);

  // Sites no posture buries, judged on a few fixed seeds' motion so that the layout
  // does not depend on options.seed.
  std::vector<detail::Posture> probes;
  for (std::uint64_t seed = 1; seed <= 5; ++seed) {
    const ArmMotion motion(seed);
    for (int i = 0; i < 300; ++i) probes.push_back(motion.at(0.05 * i));
  }
  detail::addMarkerLayouts(body, options.dense ? 15 : 4, options, probes);
  return detail::makeKinematicSubject(std::move(body), std::make_unique<ArmMotion>(options.seed),
                                      options);
}

}  // namespace mocap::sim
