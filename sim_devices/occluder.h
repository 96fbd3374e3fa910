// Body parts that hide markers from cameras: capsules (a segment's flesh).
#pragma once

#include <Eigen/Core>
#include <span>

namespace mocap::sim {

// All points within radius_m of the segment [a_in_world, b_in_world].
struct Capsule {
  Eigen::Vector3d a_in_world = Eigen::Vector3d::Zero();
  Eigen::Vector3d b_in_world = Eigen::Vector3d::Zero();
  double radius_m = 0.0;
};

// True when the open segment from `from_in_world` to `to_in_world` passes through
// any capsule. The last `end_clearance_m` of the segment (at `to`) is ignored so
// that a marker sitting on the skin is not hidden by its own body part.
bool segmentBlocked(const Eigen::Vector3d& from_in_world, const Eigen::Vector3d& to_in_world,
                    std::span<const Capsule> capsules, double end_clearance_m);

}  // namespace mocap::sim
