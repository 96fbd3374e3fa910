// The simulator's ground truth beside a marker file (`truth.json`, written by
// `mocap simulate`, read by `mocap fit --truth`): per frame, each bone's pose and each
// joint's world centre and hinge axis, plus the constant joint parameters in the
// segment frames (the frames of `sim_devices/subject.h`, which are also the frames of
// the rest positions in the accompanying model.yaml).
//
//   {"version": 1, "scenario": "arm", "seed": 1, "rate_hz": 120, "sta_mm": 0, "noise_mm": 0.5,
//    "segments": ["thorax", ...],
//    "joints": [{"name", "type", "parent", "child", "centre_in_parent_m", "centre_in_child_m",
//                "axis_in_parent", "axis_in_child"}],
//    "frames": [{"frame": 0, "time_s": 0,
//                "bones": [{"rotation": [r00, r01, ..., r22] (row-major), "translation_m": [x, y, z]}],
//                "joints": [{"centre_m": [x, y, z], "axis": [x, y, z]}]}]}
//
// Bones and joints in each frame follow the order of "segments" and "joints".
#pragma once

#include <Eigen/Core>
#include <string>
#include <vector>

namespace mocap::formats {

inline constexpr int kTruthFileVersion = 1;

struct TruthJoint {
  std::string name, type, parent, child;  // type: ball | hinge
  Eigen::Vector3d centre_in_parent = Eigen::Vector3d::Zero();
  Eigen::Vector3d centre_in_child = Eigen::Vector3d::Zero();
  Eigen::Vector3d axis_in_parent = Eigen::Vector3d::Zero();  // zero for ball joints
  Eigen::Vector3d axis_in_child = Eigen::Vector3d::Zero();
};

struct TruthFrame {
  int frame = 0;
  double time_s = 0.0;
  std::vector<Eigen::Matrix3d> bone_rotation;     // world_from_segment, segment order
  std::vector<Eigen::Vector3d> bone_translation;
  std::vector<Eigen::Vector3d> joint_centre_in_world;  // joint order
  std::vector<Eigen::Vector3d> joint_axis_in_world;    // zero for ball joints
};

struct TruthFile {
  int version = kTruthFileVersion;
  std::string scenario;
  unsigned long long seed = 0;
  double rate_hz = 0.0, noise_mm = 0.0, sta_mm = 0.0;
  std::vector<std::string> segments;
  std::vector<TruthJoint> joints;
  std::vector<TruthFrame> frames;
  int jointIndex(const std::string& name) const;  // -1 when absent
};

// Throw std::runtime_error naming the file, the field and what was expected.
void writeTruthFile(const std::string& path, const TruthFile& truth);
TruthFile readTruthFile(const std::string& path);

}  // namespace mocap::formats
