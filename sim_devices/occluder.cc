#include "sim_devices/occluder.h"

#include <algorithm>
#include <cmath>

namespace mocap::sim {
namespace {

// Squared distance between segments p(s) = p0 + s d1, q(t) = q0 + t d2, s,t in [0,1]
// (the closest-point construction of Ericson, Real-Time Collision Detection 5.1.9).
double segmentSegmentDistanceSq(const Eigen::Vector3d& p0, const Eigen::Vector3d& p1,
                                const Eigen::Vector3d& q0, const Eigen::Vector3d& q1) {
  const Eigen::Vector3d d1 = p1 - p0, d2 = q1 - q0, r = p0 - q0;
  const double a = d1.squaredNorm(), e = d2.squaredNorm(), f = d2.dot(r);
  double s = 0, t = 0;
  constexpr double kEps = 1e-18;
  if (a <= kEps && e <= kEps) return r.squaredNorm();
  if (a <= kEps) {
    t = std::clamp(f / e, 0.0, 1.0);
  } else {
    const double c = d1.dot(r);
    if (e <= kEps) {
      s = std::clamp(-c / a, 0.0, 1.0);
    } else {
      const double b = d1.dot(d2);
      const double denom = a * e - b * b;
      s = denom > kEps ? std::clamp((b * f - c * e) / denom, 0.0, 1.0) : 0.0;
      t = (b * s + f) / e;
      if (t < 0) {
        t = 0;
        s = std::clamp(-c / a, 0.0, 1.0);
      } else if (t > 1) {
        t = 1;
        s = std::clamp((b - c) / a, 0.0, 1.0);
      }
    }
  }
  return (p0 + s * d1 - (q0 + t * d2)).squaredNorm();
}

}  // namespace

bool segmentBlocked(const Eigen::Vector3d& from_in_world, const Eigen::Vector3d& to_in_world,
                    std::span<const Capsule> capsules, double end_clearance_m) {
  const Eigen::Vector3d d = to_in_world - from_in_world;
  const double length = d.norm();
  if (length <= end_clearance_m) return false;
  const Eigen::Vector3d end = from_in_world + d * ((length - end_clearance_m) / length);
  for (const Capsule& c : capsules) {
    if (segmentSegmentDistanceSq(from_in_world, end, c.a_in_world, c.b_in_world) <
        c.radius_m * c.radius_m)
      return true;
  }
  return false;
}

}  // namespace mocap::sim
