// Synthetic ground truth for the quadratic deformation model's tests: markers on a
// limb-like segment (a 0.3 m long, ~0.1 m thick cylinder along the bone's x axis whose
// marker radii vary, as skin over muscle does, so the markers are not on a quadric),
// a smoothly moving bone, and a soft-tissue displacement that is exactly quadratic in
// the rest position centred at the fitted markers' centroid c:
//   x_fp = R_f (s_p + [Q_f C_f] q(s_p - c)) + t_f,  q = the 6 quadratic terms of s~,
// so the true model is D_f = R_f [I | Q_f | C_f] and t~_f = R_f c + t_f. [Q_f C_f] is a
// zero-mean sum of sinusoids scaled so that the largest displacement of any marker at
// any frame is bulge_max_m.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <numbers>
#include <random>
#include <vector>

#include "fitting/quadratic_model.h"
#include "fitting/segment_fit.h"

namespace mocap::fitting::testing {

struct LimbOptions {
  int markers = 16;  // fitted markers: columns 0 .. markers-1
  int held_out = 0;  // further columns, deformed alike, left out of the fit
  int frames = 300;
  double length_m = 0.3;
  double radius_m = 0.05;
  double radius_jitter_m = 0.012;  // uniform +-; 0 puts every marker on one cylinder (a quadric)
  double bulge_max_m = 0.015;
  double noise_m = 0.0;  // per-axis Gaussian noise added to `observed`
  unsigned seed = 1;
};

struct LimbSequence {
  Eigen::Matrix3Xd rest_in_bone;               // 3 x (markers + held_out)
  Eigen::Vector3d centre_in_bone;              // c: centroid of the fitted markers' rest positions
  std::vector<Eigen::Matrix3d> bone_rotation;  // world_from_bone
  std::vector<Eigen::Vector3d> bone_translation;
  std::vector<Eigen::Matrix<double, 3, 6>> quadratic_block;  // [Q_f C_f], 1/m
  MarkerMatrix truth;                                        // 3F x (markers + held_out), noise-free
  MarkerMatrix observed;                                     // truth + noise
  double displacement_rms_m = 0.0;                           // RMS soft-tissue displacement over markers and frames

  int frames() const { return static_cast<int>(bone_rotation.size()); }
  Eigen::Matrix<double, 3, 9> trueDeformation(int f) const {
    Eigen::Matrix<double, 3, 9> d;
    d << bone_rotation[f], bone_rotation[f] * quadratic_block[f];
    return d;
  }
  Eigen::Vector3d trueTranslation(int f) const { return bone_rotation[f] * centre_in_bone + bone_translation[f]; }
};

inline LimbSequence makeLimbSequence(const LimbOptions& o) {
  std::mt19937 rng(o.seed);
  std::uniform_real_distribution<double> unit(0.0, 1.0);
  std::normal_distribution<double> gauss(0.0, 1.0);
  const int total = o.markers + o.held_out;
  LimbSequence seq;
  seq.rest_in_bone.resize(3, total);
  for (int p = 0; p < total; ++p) {
    // Stratified along the limb, so every stretch of it carries markers.
    const double along = (static_cast<double>(p % o.markers) + unit(rng)) / o.markers;
    const double x = (along - 0.5) * o.length_m;
    const double angle = 2.0 * std::numbers::pi * unit(rng);
    const double r = o.radius_m + o.radius_jitter_m * (2.0 * unit(rng) - 1.0);
    seq.rest_in_bone.col(p) << x, r * std::cos(angle), r * std::sin(angle);
  }
  seq.centre_in_bone = seq.rest_in_bone.leftCols(o.markers).rowwise().mean();

  std::vector<Eigen::Matrix<double, 3, 6>> basis(3);
  std::vector<double> phase(3), cycles = {1.0, 2.0, 3.0};
  for (int k = 0; k < 3; ++k) {
    for (int i = 0; i < 18; ++i) basis[k].data()[i] = gauss(rng);
    phase[k] = 2.0 * std::numbers::pi * unit(rng);
  }
  const int frames = o.frames;
  seq.quadratic_block.resize(frames);
  for (int f = 0; f < frames; ++f) {
    const double tau = static_cast<double>(f) / frames;  // whole cycles: zero mean over the sequence
    seq.quadratic_block[f].setZero();
    for (int k = 0; k < 3; ++k)
      seq.quadratic_block[f] += std::sin(2.0 * std::numbers::pi * cycles[k] * tau + phase[k]) * basis[k];
  }
  auto displacement = [&](int f, int p) {
    const Eigen::Matrix<double, 9, 1> a = augmentedShape(seq.rest_in_bone.col(p) - seq.centre_in_bone);
    return Eigen::Vector3d(seq.quadratic_block[f] * a.tail<6>());
  };
  double largest = 0.0;
  for (int f = 0; f < frames; ++f)
    for (int p = 0; p < total; ++p) largest = std::max(largest, displacement(f, p).norm());
  for (auto& b : seq.quadratic_block) b *= o.bulge_max_m / largest;

  seq.bone_rotation.resize(frames);
  seq.bone_translation.resize(frames);
  seq.truth.resize(3 * frames, total);
  double displacement_sq = 0.0;
  for (int f = 0; f < frames; ++f) {
    const double tau = static_cast<double>(f) / frames;
    // Up to ~40 degrees about each axis, in a smooth, non-planar path.
    const Eigen::Vector3d rotvec(0.7 * std::sin(2.0 * std::numbers::pi * tau),
                                 0.5 * std::sin(4.0 * std::numbers::pi * tau + 1.0),
                                 0.6 * std::cos(2.0 * std::numbers::pi * tau + 0.3) - 0.2);
    seq.bone_rotation[f] = Eigen::AngleAxisd(rotvec.norm(), rotvec.normalized()).toRotationMatrix();
    seq.bone_translation[f] << 0.4 * std::sin(2.0 * std::numbers::pi * tau),
        0.2 * std::cos(2.0 * std::numbers::pi * tau), 1.0 + 0.1 * tau;
    for (int p = 0; p < total; ++p) {
      const Eigen::Vector3d d = displacement(f, p);
      displacement_sq += d.squaredNorm();
      seq.truth.block<3, 1>(3 * f, p) = seq.bone_rotation[f] * (seq.rest_in_bone.col(p) + d) + seq.bone_translation[f];
    }
  }
  seq.displacement_rms_m = std::sqrt(displacement_sq / (static_cast<double>(frames) * total));
  seq.observed = seq.truth;
  if (o.noise_m > 0.0)
    for (Eigen::Index i = 0; i < seq.observed.size(); ++i) seq.observed.data()[i] += o.noise_m * gauss(rng);
  return seq;
}

}  // namespace mocap::fitting::testing
