// Subject base class, option checks, the scenario registry and the deterministic
// helpers (hash randomness, smooth signals) the scenarios share.
#include <algorithm>
#include <cmath>
#include <sstream>
#include <stdexcept>

#include "sim_devices/subject.h"
#include "sim_devices/subject_kinematics.h"

namespace mocap::sim {

namespace {

bool fail(std::string* error, const std::string& message) {
  if (error) *error = message;
  return false;
}

std::string rangeMessage(const char* field, double lo, double hi, double value,
                         const char* unit) {
  std::ostringstream s;
  s << field << " must be in [" << lo << ", " << hi << "] " << unit << ", got " << value;
  return s.str();
}

}  // namespace

bool SubjectOptions::IsValid(std::string* error) const {
  // Written as !(in range) so that NaN fails too.
  if (!(sta_rms_m >= 0.0 && sta_rms_m <= 0.05))
    return fail(error, rangeMessage("SubjectOptions.sta_rms_m", 0, 0.05, sta_rms_m, "m"));
  if (!(noise_m >= 0.0 && noise_m <= 0.01))
    return fail(error, rangeMessage("SubjectOptions.noise_m", 0, 0.01, noise_m, "m"));
  if (!(marker_diameter_m >= 0.003 && marker_diameter_m <= 0.05))
    return fail(error, rangeMessage("SubjectOptions.marker_diameter_m", 0.003, 0.05,
                                    marker_diameter_m, "m"));
  if (!(duration_hint_s >= 1.0 && duration_hint_s <= 3600.0))
    return fail(error, rangeMessage("SubjectOptions.duration_hint_s", 1, 3600,
                                    duration_hint_s, "s"));
  return true;
}

bool WandOptions::IsValid(std::string* error) const {
  if (!(length_m >= 0.1 && length_m <= 1.0))
    return fail(error, rangeMessage("WandOptions.length_m", 0.1, 1.0, length_m, "m"));
  if (!(middle_fraction >= 0.15 && middle_fraction <= 0.85))
    return fail(error, rangeMessage("WandOptions.middle_fraction", 0.15, 0.85,
                                    middle_fraction, "(fraction of the length)"));
  if (std::abs(middle_fraction - 0.5) < 0.05) {
    std::ostringstream s;
    s << "WandOptions.middle_fraction must be at least 0.05 away from 0.5 (unequal gaps), got "
      << middle_fraction;
    return fail(error, s.str());
  }
  return true;
}

Subject::Subject(std::vector<SegmentDescription> segments, std::vector<JointDescription> joints,
                 std::vector<MarkerDescription> markers)
    : segments_(std::move(segments)), joints_(std::move(joints)), markers_(std::move(markers)) {}

Subject::~Subject() = default;

int Subject::segmentIndex(std::string_view name) const {
  for (std::size_t i = 0; i < segments_.size(); ++i)
    if (segments_[i].name == name) return static_cast<int>(i);
  return -1;
}

int Subject::markerIndex(std::string_view label) const {
  for (std::size_t i = 0; i < markers_.size(); ++i)
    if (markers_[i].label == label) return static_cast<int>(i);
  return -1;
}

const std::vector<std::string>& subjectScenarios() {
  static const std::vector<std::string> names = {"wand", "lframe", "arm", "leg"};
  return names;
}

std::unique_ptr<Subject> makeSubject(std::string_view scenario, const SubjectOptions& options) {
  if (scenario == "wand") return makeWand(options);
  if (scenario == "lframe") return makeLFrame(options);
  if (scenario == "arm") return makeArm(options);
  if (scenario == "leg") return makeLeg(options);
  if (scenario == "empty") return makeEmptyScene(options);
  throw std::invalid_argument("makeSubject: unknown scenario '" + std::string(scenario) +
                              "' (expected wand, lframe, arm, leg or empty)");
}

namespace detail {

std::uint64_t mix64(std::uint64_t x) {
  x += 0x9e3779b97f4a7c15ULL;
  x = (x ^ (x >> 30)) * 0xbf58476d1ce4e5b9ULL;
  x = (x ^ (x >> 27)) * 0x94d049bb133111ebULL;
  return x ^ (x >> 31);
}

std::uint64_t hashKey(std::uint64_t seed, std::uint64_t a, std::uint64_t b, std::uint64_t c) {
  // Chained so that each key component passes through a full mix before the next is
  // folded in; (a, b) and (b, a) give unrelated outputs.
  return mix64(mix64(mix64(mix64(seed) ^ a) ^ b) ^ c);
}

double uniformFromHash(std::uint64_t h) {
  return (static_cast<double>(h >> 11) + 0.5) * 0x1.0p-53;
}

double gaussianFromHash(std::uint64_t h1, std::uint64_t h2) {
  const double u1 = uniformFromHash(h1), u2 = uniformFromHash(h2);
  return std::sqrt(-2.0 * std::log(u1)) * std::cos(kTwoPi * u2);
}

double DrawSequence::uniform(double lo, double hi) {
  return lo + (hi - lo) * uniformFromHash(hashKey(seed_, domain_, counter_++, 0x55));
}

double DrawSequence::gaussian() {
  const std::uint64_t h1 = hashKey(seed_, domain_, counter_, 0x61);
  const std::uint64_t h2 = hashKey(seed_, domain_, counter_, 0x62);
  ++counter_;
  return gaussianFromHash(h1, h2);
}

Eigen::Vector3d DrawSequence::gaussianVector() {
  const double x = gaussian(), y = gaussian(), z = gaussian();
  return {x, y, z};
}

std::uint64_t hashString(const std::string& s) {
  std::uint64_t h = 0xcbf29ce484222325ULL;  // FNV-1a, then mixed
  for (unsigned char c : s) h = (h ^ c) * 0x100000001b3ULL;
  return mix64(h);
}

PeriodicCurve::PeriodicCurve(std::vector<std::pair<double, double>> keys) {
  if (keys.size() < 2) throw std::invalid_argument("PeriodicCurve: needs >= 2 key points");
  std::sort(keys.begin(), keys.end());
  for (const auto& [x, y] : keys) {
    if (!(x >= 0.0 && x < 1.0))
      throw std::invalid_argument("PeriodicCurve: key phases must be in [0, 1)");
    if (!x_.empty() && x <= x_.back())
      throw std::invalid_argument("PeriodicCurve: key phases must be distinct");
    x_.push_back(x);
    y_.push_back(y);
  }
  const std::size_t n = x_.size();
  auto width = [&](std::size_t i) {  // interval i runs from key i to key i+1 (wrapping)
    return i + 1 < n ? x_[i + 1] - x_[i] : x_[0] + 1.0 - x_[i];
  };
  auto secant = [&](std::size_t i) { return (y_[(i + 1) % n] - y_[i]) / width(i); };
  slope_.resize(n);
  for (std::size_t i = 0; i < n; ++i) {
    const std::size_t prev = (i + n - 1) % n;
    const double d0 = secant(prev), d1 = secant(i);
    const double h0 = width(prev), h1 = width(i);
    // Fritsch-Butland: zero at extrema, weighted harmonic mean elsewhere, which keeps
    // each piece monotone between its keys.
    slope_[i] = d0 * d1 <= 0.0 ? 0.0
                               : 3.0 * (h0 + h1) / ((2.0 * h1 + h0) / d0 + (h1 + 2.0 * h0) / d1);
  }
}

double PeriodicCurve::operator()(double phase) const {
  double p = phase - std::floor(phase);
  const std::size_t n = x_.size();
  // Interval containing p: the last key <= p, or the wrap interval from the last key.
  std::size_t i = n - 1;
  for (std::size_t k = 0; k < n; ++k)
    if (x_[k] <= p) i = k;
  if (p < x_[0]) p += 1.0;
  const double x0 = x_[i];
  const double h = i + 1 < n ? x_[i + 1] - x0 : x_[0] + 1.0 - x0;
  const double y0 = y_[i], y1 = y_[(i + 1) % n];
  const double s = (p - x0) / h, s2 = s * s, s3 = s2 * s;
  return (2 * s3 - 3 * s2 + 1) * y0 + (s3 - 2 * s2 + s) * h * slope_[i] +
         (-2 * s3 + 3 * s2) * y1 + (s3 - s2) * h * slope_[(i + 1) % n];
}

double PeriodicCurve::minValue() const { return *std::min_element(y_.begin(), y_.end()); }
double PeriodicCurve::maxValue() const { return *std::max_element(y_.begin(), y_.end()); }

double SweepSignal::operator()(double t) const {
  // Modulation depth 0.5 at 0.6 f keeps dPhi/dt >= 2 pi f (1 - 0.3) > 0.
  const double phi =
      kTwoPi * frequency_hz * t + phase0 + 0.5 * std::sin(kTwoPi * 0.6 * frequency_hz * t + phase1);
  return lo + (hi - lo) * 0.5 * (1.0 - std::cos(phi));
}

double WobbleSignal::operator()(double t) const {
  static constexpr double kWeight[3] = {0.7, 0.2, 0.1};
  double v = 0.0;
  for (int i = 0; i < 3; ++i) v += kWeight[i] * std::sin(kTwoPi * frequency_hz[i] * t + phase[i]);
  return v;
}

SweepSignal makeSweep(DrawSequence& draws, double lo, double hi, double frequency_hz) {
  SweepSignal s;
  s.lo = lo;
  s.hi = hi;
  s.frequency_hz = frequency_hz * draws.uniform(0.92, 1.08);
  s.phase0 = draws.uniform(0.0, kTwoPi);
  s.phase1 = draws.uniform(0.0, kTwoPi);
  return s;
}

WobbleSignal makeWobble(DrawSequence& draws, double base_frequency_hz) {
  // Ratios near 1 : 2.37 : 3.91 are far from small rationals, so the sum does not
  // repeat over any practical duration.
  static constexpr double kRatio[3] = {1.0, 2.37, 3.91};
  WobbleSignal w;
  for (int i = 0; i < 3; ++i) {
    w.frequency_hz[i] = base_frequency_hz * kRatio[i] * draws.uniform(0.95, 1.05);
    w.phase[i] = draws.uniform(0.0, kTwoPi);
  }
  return w;
}

Eigen::Matrix3d rotX(double a) { return Eigen::AngleAxisd(a, Eigen::Vector3d::UnitX()).matrix(); }
Eigen::Matrix3d rotY(double a) { return Eigen::AngleAxisd(a, Eigen::Vector3d::UnitY()).matrix(); }
Eigen::Matrix3d rotZ(double a) { return Eigen::AngleAxisd(a, Eigen::Vector3d::UnitZ()).matrix(); }

Eigen::Matrix3d limbNeutral() {
  Eigen::Matrix3d r;
  r.col(0) = Eigen::Vector3d::UnitY();
  r.col(1) = Eigen::Vector3d::UnitX();
  r.col(2) = -Eigen::Vector3d::UnitZ();
  return r;
}

SegmentModel limbSegment(const std::string& name, int parent, double length_m, double radius_m,
                         double axial_lo_m, double axial_hi_m, double angle_lo_deg,
                         double angle_hi_deg, const std::string& label_prefix) {
  SegmentModel s;
  s.description.name = name;
  s.description.length_m = length_m;
  s.description.capsule_radius_m = radius_m;
  s.parent = parent;
  s.has_capsule = true;
  s.capsule_b_in_segment = Eigen::Vector3d(0, 0, length_m);
  s.skin = {axial_lo_m, axial_hi_m, angle_lo_deg * kDeg, angle_hi_deg * kDeg,
            Eigen::Vector3d::UnitX()};
  s.label_prefix = label_prefix;
  return s;
}

void validateOrThrow(const SubjectOptions& options) {
  std::string error;
  if (!options.IsValid(&error)) throw std::invalid_argument(error);
}

}  // namespace detail
}  // namespace mocap::sim
