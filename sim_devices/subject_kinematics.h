// Internal to sim_devices/subject_*.cc: the kinematic chain, marker layouts, the
// soft-tissue model and the small deterministic helpers the scenarios share.
// Not part of the public API (include sim_devices/subject.h instead).
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cstdint>
#include <memory>
#include <numbers>
#include <string>
#include <utility>
#include <vector>

#include "sim_devices/subject.h"

namespace mocap::sim::detail {

// ---- Counter-based randomness: no state shared between calls. ----

// SplitMix64 finaliser (Steele, Lea, Flood 2014): a bijective 64-bit mix.
std::uint64_t mix64(std::uint64_t x);
std::uint64_t hashKey(std::uint64_t seed, std::uint64_t a, std::uint64_t b = 0,
                      std::uint64_t c = 0);
double uniformFromHash(std::uint64_t h);  // in (0, 1)
// Standard normal from two hashes (Box-Muller).
double gaussianFromHash(std::uint64_t h1, std::uint64_t h2);

// A sequence of draws keyed on (seed, domain, counter); used only while building a
// subject, never inside sample().
class DrawSequence {
 public:
  DrawSequence(std::uint64_t seed, std::uint64_t domain) : seed_(seed), domain_(domain) {}
  double uniform(double lo = 0.0, double hi = 1.0);
  double gaussian();
  Eigen::Vector3d gaussianVector();

 private:
  std::uint64_t seed_, domain_, counter_ = 0;
};

std::uint64_t hashString(const std::string& s);

// ---- Smooth signals. ----

// Periodic curve through key points (phase in [0, 1), value), interpolated by a
// monotone cubic Hermite (Fritsch-Butland slopes): no overshoot, so the key points'
// extremes are the curve's extremes.
class PeriodicCurve {
 public:
  explicit PeriodicCurve(std::vector<std::pair<double, double>> keys);
  double operator()(double phase) const;
  double minValue() const;
  double maxValue() const;

 private:
  std::vector<double> x_, y_, slope_;
};

// lo + (hi - lo) (1 - cos Phi(t)) / 2 with Phi = 2 pi f t + phi0 + m sin(2 pi 0.6 f t + phi1),
// m = 0.5: every cycle sweeps [lo, hi], the speed varies, it never repeats exactly.
struct SweepSignal {
  double lo = 0, hi = 0, frequency_hz = 0, phase0 = 0, phase1 = 0;
  double operator()(double t) const;
};

// Sum of three sinusoids with weights 0.7, 0.2, 0.1, each in [-1, 1] overall.
struct WobbleSignal {
  double frequency_hz[3] = {0, 0, 0};
  double phase[3] = {0, 0, 0};
  double operator()(double t) const;
};
SweepSignal makeSweep(DrawSequence& draws, double lo, double hi, double frequency_hz);
WobbleSignal makeWobble(DrawSequence& draws, double base_frequency_hz);

// ---- Body model. ----

// Skin region where a segment's markers may sit, in cylindrical coordinates about the
// capsule axis: axial position s from capsule end a, angle psi from `reference_dir`
// towards axis x reference_dir.
struct SkinRegion {
  double axial_lo_m = 0, axial_hi_m = 0;
  double angle_lo_rad = 0, angle_hi_rad = 0;
  Eigen::Vector3d reference_dir = Eigen::Vector3d::UnitX();
};

struct SegmentModel {
  SegmentDescription description;
  int parent = -1;
  bool has_capsule = false;
  Eigen::Vector3d capsule_a_in_segment = Eigen::Vector3d::Zero();
  Eigen::Vector3d capsule_b_in_segment = Eigen::Vector3d::Zero();
  SkinRegion skin;
  std::string label_prefix;  // markers are label_prefix + 1..n
};

enum class JointParam {
  Hinge,      // R = AngleAxis(q0, axis_in_child)
  CardanXYZ,  // R = Rx(q0) Ry(q1) Rz(q2)
  GlobeZXZ,   // R = Rz(q0) Rx(q1) Rz(q2): plane of elevation, elevation, axial rotation
};

struct JointModel {
  std::string name;
  JointParam param = JointParam::CardanXYZ;
  int parent = -1, child = -1;
  Eigen::Vector3d centre_in_parent = Eigen::Vector3d::Zero();
  Eigen::Matrix3d parent_from_child_neutral = Eigen::Matrix3d::Identity();
  Eigen::Vector3d axis_in_child = Eigen::Vector3d::UnitX();  // hinges only, unit
  int angle_count() const { return param == JointParam::Hinge ? 1 : 3; }
};

struct MarkerModel {
  MarkerDescription description;
  int segment = -1;
};

struct BodyModel {
  std::string name;
  std::vector<SegmentModel> segments;  // root first, parents before children
  std::vector<JointModel> joints;      // child segments in increasing order
  std::vector<MarkerModel> markers;
  bool soft_tissue = false;            // false: rigid object, sta_rms_m ignored
};

// Joint angles and root pose at one instant.
struct Posture {
  Eigen::Isometry3d world_from_root = Eigen::Isometry3d::Identity();
  std::vector<Eigen::Vector3d> angles;  // per joint (hinges use [0]), radians
};

class Motion {
 public:
  virtual ~Motion() = default;
  // Pure and thread-safe.
  virtual Posture at(double time_s) const = 0;
};

Eigen::Matrix3d jointRotation(const JointModel& joint, const Eigen::Vector3d& angles);
// world_from_segment for every segment.
std::vector<Eigen::Isometry3d> forwardKinematics(const BodyModel& body, const Posture& posture);

// A limb segment with its capsule along z from the origin to (0, 0, length) and
// markers allowed at axial [axial_lo, axial_hi] m, angles [angle_lo, angle_hi] deg from x.
SegmentModel limbSegment(const std::string& name, int parent, double length_m, double radius_m,
                         double axial_lo_m, double axial_hi_m, double angle_lo_deg,
                         double angle_hi_deg, const std::string& label_prefix);

// Marker radius + 2 mm: how far a marker centre sits outside its capsule.
double skinOffset(const SubjectOptions& options);

// Places `count` markers on each segment with a capsule inside its SkinRegion under
// the constraints stated in subject.h, and at least 5 mm outside every other
// segment's capsule at each of `probe_postures` (sites the motion never buries). The
// draws are keyed on the segment name only; pass seed-independent postures so the
// layout does not depend on SubjectOptions::seed. Throws std::logic_error if a region
// cannot hold them (a bug in a scenario).
void addMarkerLayouts(BodyModel& body, int count, const SubjectOptions& options,
                      const std::vector<Posture>& probe_postures);

// Times at which window statistics (STA normalisation, floor contact) are taken.
std::vector<double> windowSamples(double duration_s);

// Builds a subject from a body and its motion; validates options.
std::unique_ptr<Subject> makeKinematicSubject(BodyModel body, std::unique_ptr<Motion> motion,
                                              const SubjectOptions& options);

void validateOrThrow(const SubjectOptions& options);

// root_from_limb of a limb hanging straight down from a root facing +x: limb x to the
// root's left (+y), limb y forward (+x), limb z down.
Eigen::Matrix3d limbNeutral();

Eigen::Matrix3d rotX(double a);
Eigen::Matrix3d rotY(double a);
Eigen::Matrix3d rotZ(double a);
constexpr double kPi = std::numbers::pi;
constexpr double kDeg = kPi / 180.0;
constexpr double kTwoPi = 2.0 * kPi;

}  // namespace mocap::sim::detail
