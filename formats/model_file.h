// The subject model file (`model.yaml`): segments with their marker labels and,
// optionally, each marker's rest position in the segment frame (the labelling
// template), and the joints between segments.
//
//   version: 1
//   name: arm
//   segments:
//     thorax: [STRN, CLAV, C7, T10]
//     upper_arm: [UA1, UA2, UA3, UA4]
//   joints:
//     - {name: shoulder, type: ball, parent: thorax, child: upper_arm}
//   rest_positions_m:          # optional, metres, in the segment's frame
//     STRN: [0.12, 0.01, -0.18]
#pragma once

#include <Eigen/Core>
#include <optional>
#include <string>
#include <vector>

namespace mocap::formats {

inline constexpr int kModelFileVersion = 1;

struct ModelSegment {
  std::string name;
  std::vector<std::string> labels;
  // Same order as labels; empty when the file gives no rest positions.
  std::vector<Eigen::Vector3d> rest_positions_in_segment;
};

struct ModelJoint {
  std::string name;
  std::string type;  // "ball" | "hinge"
  std::string parent, child;
};

struct SubjectModel {
  int version = kModelFileVersion;
  std::string name;
  std::vector<ModelSegment> segments;
  std::vector<ModelJoint> joints;
  bool hasRestPositions() const;
};

// Throws std::runtime_error naming the file, the field and what was expected.
SubjectModel readModelFile(const std::string& path);
void writeModelFile(const std::string& path, const SubjectModel& model);

}  // namespace mocap::formats
