// Rigid calibration objects: the three-marker wand and the L-frame (subject.h).
#include <cmath>
#include <stdexcept>

#include "sim_devices/subject_kinematics.h"

namespace mocap::sim {
namespace {

using detail::kDeg;
using detail::kTwoPi;

class WandMotion final : public detail::Motion {
 public:
  WandMotion(const WandOptions& wand, std::uint64_t seed) : length_(wand.length_m) {
    detail::DrawSequence draws(seed, 0x3a4d0001ULL);
    x_ = detail::makeWobble(draws, 0.15);
    y_ = detail::makeWobble(draws, 0.13);
    z_ = detail::makeWobble(draws, 0.19);
    elevation_ = detail::makeWobble(draws, 0.17);
    azimuth_phase_ = draws.uniform(0.0, kTwoPi);
    azimuth_mod_phase_ = draws.uniform(0.0, kTwoPi);
    roll_phase_ = draws.uniform(0.0, kTwoPi);
  }

  detail::Posture at(double t) const override {
    // The margins keep both ends at least 0.1 m inside the volume whatever the direction.
    const double half = 0.5 * length_;
    const Eigen::Vector3d centre((1.4 - half) * x_(t), (1.4 - half) * y_(t),
                                 1.0 + (0.9 - half) * z_(t));
    // Azimuth keeps turning (its rate stays >= 2 pi 0.14 rad/s) while the elevation
    // swings, so the direction visits the whole sphere but the poles' 10 deg caps.
    const double azimuth = kTwoPi * 0.23 * t + azimuth_phase_ +
                           1.2 * std::sin(kTwoPi * 0.07 * t + azimuth_mod_phase_);
    const double elevation = 80.0 * kDeg * elevation_(t);
    const double roll = kTwoPi * 0.07 * t + roll_phase_;
    detail::Posture p;
    p.world_from_root.linear() = detail::rotZ(azimuth) *
                                 detail::rotY(0.5 * detail::kPi - elevation) * detail::rotZ(roll);
    p.world_from_root.translation() = centre - half * p.world_from_root.linear().col(2);
    return p;
  }

 private:
  double length_;
  detail::WobbleSignal x_, y_, z_, elevation_;
  double azimuth_phase_, azimuth_mod_phase_, roll_phase_;
};

class StaticMotion final : public detail::Motion {
 public:
  explicit StaticMotion(const Eigen::Isometry3d& world_from_root) : pose_(world_from_root) {}
  detail::Posture at(double) const override {
    detail::Posture p;
    p.world_from_root = pose_;
    return p;
  }

 private:
  Eigen::Isometry3d pose_;
};

detail::SegmentModel rigidSegment(const std::string& name, double length_m) {
  detail::SegmentModel s;
  s.description.name = name;
  s.description.length_m = length_m;
  s.has_capsule = false;
  return s;
}

void addMarker(detail::BodyModel& body, const std::string& label, const Eigen::Vector3d& p) {
  detail::MarkerModel m;
  m.description.label = label;
  m.description.segment = body.segments[0].description.name;
  m.description.position_in_segment = p;
  m.segment = 0;
  body.markers.push_back(m);
}

}  // namespace

std::unique_ptr<Subject> makeWand(const SubjectOptions& options, const WandOptions& wand) {
  detail::validateOrThrow(options);
  std::string error;
  if (!wand.IsValid(&error)) throw std::invalid_argument(error);
  detail::BodyModel body;
  body.name = "wand";
  body.segments.push_back(rigidSegment("wand", wand.length_m));
  addMarker(body, "W1", Eigen::Vector3d::Zero());
  addMarker(body, "W2", Eigen::Vector3d(0, 0, wand.middle_fraction * wand.length_m));
  addMarker(body, "W3", Eigen::Vector3d(0, 0, wand.length_m));
  return detail::makeKinematicSubject(std::move(body),
                                      std::make_unique<WandMotion>(wand, options.seed), options);
}

std::unique_ptr<Subject> makeLFrame(const SubjectOptions& options) {
  detail::validateOrThrow(options);
  detail::BodyModel body;
  body.name = "lframe";
  body.segments.push_back(rigidSegment("lframe", 0.50));
  const double r = 0.5 * options.marker_diameter_m;
  addMarker(body, "LF_CORNER", Eigen::Vector3d(0, 0, r));
  addMarker(body, "LF_LONG_MID", Eigen::Vector3d(0.18, 0, r));
  addMarker(body, "LF_LONG_END", Eigen::Vector3d(0.50, 0, r));
  addMarker(body, "LF_SHORT_END", Eigen::Vector3d(0, 0.30, r));
  // A small offset from the world origin, so that a floor calibration has something
  // to recover; it stays flat on the floor (rotation about z only).
  Eigen::Isometry3d world_from_lframe = Eigen::Isometry3d::Identity();
  world_from_lframe.linear() = detail::rotZ(7.0 * kDeg);
  world_from_lframe.translation() = Eigen::Vector3d(0.12, -0.08, 0.0);
  return detail::makeKinematicSubject(
      std::move(body), std::make_unique<StaticMotion>(world_from_lframe), options);
}

std::unique_ptr<Subject> makeEmptyScene(const SubjectOptions& options) {
  detail::validateOrThrow(options);
  detail::BodyModel body;
  body.name = "empty";
  body.segments.push_back(rigidSegment("nothing", 0.0));
  return detail::makeKinematicSubject(std::move(body),
                                      std::make_unique<StaticMotion>(Eigen::Isometry3d::Identity()), options);
}

}  // namespace mocap::sim
