#include "formats/model_file.h"

#include <yaml-cpp/yaml.h>

#include <fstream>
#include <set>
#include <stdexcept>

namespace mocap::formats {
namespace {

[[noreturn]] void fail(const std::string& path, const std::string& field, const std::string& what) {
  throw std::runtime_error(path + ": " + field + ": " + what);
}

}  // namespace

bool SubjectModel::hasRestPositions() const {
  for (const ModelSegment& s : segments)
    if (s.rest_positions_in_segment.size() != s.labels.size()) return false;
  return !segments.empty();
}

namespace {
SubjectModel parseModel(const std::string& path, const YAML::Node& root);
}

SubjectModel readModelFile(const std::string& path) {
  YAML::Node root;
  try {
    root = YAML::LoadFile(path);
  } catch (const YAML::BadFile&) {
    throw std::runtime_error(path + ": cannot open the model file");
  } catch (const YAML::Exception& e) {
    throw std::runtime_error(path + ": not valid YAML: " + e.what());
  }
  try {
    return parseModel(path, root);
  } catch (const YAML::Exception& e) {
    // A value of the wrong type (a word where a number belongs); yaml-cpp's
    // message carries the line and column.
    throw std::runtime_error(path + ": wrong type of value: " + e.what());
  }
}

namespace {
SubjectModel parseModel(const std::string& path, const YAML::Node& root) {
  if (!root.IsMap()) fail(path, "(top level)", "expected a mapping with version, segments, joints");
  SubjectModel model;
  if (!root["version"]) fail(path, "version", "missing (expected " + std::to_string(kModelFileVersion) + ")");
  try {
    model.version = root["version"].as<int>();
  } catch (const YAML::Exception&) {
    fail(path, "version", "expected an integer");
  }
  if (model.version != kModelFileVersion)
    fail(path, "version", "unsupported version " + std::to_string(model.version) + " (this build reads " +
                              std::to_string(kModelFileVersion) + ")");
  if (root["name"]) model.name = root["name"].as<std::string>();
  const YAML::Node segments = root["segments"];
  if (!segments || !segments.IsMap() || segments.size() == 0)
    fail(path, "segments", "expected a mapping of segment name to a list of marker labels");
  std::set<std::string> labels_seen;
  for (const auto& entry : segments) {
    ModelSegment segment;
    segment.name = entry.first.as<std::string>();
    const std::string field = "segments." + segment.name;
    if (!entry.second.IsSequence() || entry.second.size() == 0)
      fail(path, field, "expected a non-empty list of marker labels");
    for (const auto& label : entry.second) {
      const std::string l = label.as<std::string>();
      if (!labels_seen.insert(l).second) fail(path, field, "label '" + l + "' is used twice in the model");
      segment.labels.push_back(l);
    }
    model.segments.push_back(std::move(segment));
  }
  if (const YAML::Node joints = root["joints"]) {
    if (!joints.IsSequence()) fail(path, "joints", "expected a list of {name, type, parent, child}");
    for (std::size_t i = 0; i < joints.size(); ++i) {
      const YAML::Node j = joints[i];
      const std::string field = "joints[" + std::to_string(i) + "]";
      ModelJoint joint;
      for (const char* key : {"name", "type", "parent", "child"})
        if (!j[key]) fail(path, field + "." + key, "missing");
      joint.name = j["name"].as<std::string>();
      joint.type = j["type"].as<std::string>();
      joint.parent = j["parent"].as<std::string>();
      joint.child = j["child"].as<std::string>();
      if (joint.type != "ball" && joint.type != "hinge")
        fail(path, field + ".type", "expected ball or hinge, got '" + joint.type + "'");
      auto known = [&](const std::string& name) {
        for (const ModelSegment& s : model.segments)
          if (s.name == name) return true;
        return false;
      };
      if (!known(joint.parent)) fail(path, field + ".parent", "no segment named '" + joint.parent + "'");
      if (!known(joint.child)) fail(path, field + ".child", "no segment named '" + joint.child + "'");
      model.joints.push_back(std::move(joint));
    }
  }
  if (const YAML::Node rest = root["rest_positions_m"]) {
    if (!rest.IsMap()) fail(path, "rest_positions_m", "expected a mapping of label to [x, y, z]");
    for (ModelSegment& segment : model.segments) {
      for (const std::string& label : segment.labels) {
        const YAML::Node p = rest[label];
        const std::string field = "rest_positions_m." + label;
        if (!p) fail(path, field, "missing (every label needs a rest position when any has one)");
        if (!p.IsSequence() || p.size() != 3) fail(path, field, "expected [x, y, z] in metres");
        segment.rest_positions_in_segment.emplace_back(p[0].as<double>(), p[1].as<double>(), p[2].as<double>());
      }
    }
  }
  return model;
}
}  // namespace

void writeModelFile(const std::string& path, const SubjectModel& model) {
  YAML::Emitter out;
  out << YAML::BeginMap;
  out << YAML::Key << "version" << YAML::Value << kModelFileVersion;
  if (!model.name.empty()) out << YAML::Key << "name" << YAML::Value << model.name;
  out << YAML::Key << "segments" << YAML::Value << YAML::BeginMap;
  for (const ModelSegment& s : model.segments)
    out << YAML::Key << s.name << YAML::Value << YAML::Flow << s.labels;
  out << YAML::EndMap;
  out << YAML::Key << "joints" << YAML::Value << YAML::BeginSeq;
  for (const ModelJoint& j : model.joints) {
    out << YAML::Flow << YAML::BeginMap << YAML::Key << "name" << YAML::Value << j.name << YAML::Key
        << "type" << YAML::Value << j.type << YAML::Key << "parent" << YAML::Value << j.parent
        << YAML::Key << "child" << YAML::Value << j.child << YAML::EndMap;
  }
  out << YAML::EndSeq;
  if (model.hasRestPositions()) {
    out << YAML::Key << "rest_positions_m" << YAML::Value << YAML::BeginMap;
    for (const ModelSegment& s : model.segments) {
      for (std::size_t i = 0; i < s.labels.size(); ++i) {
        const Eigen::Vector3d& p = s.rest_positions_in_segment[i];
        out << YAML::Key << s.labels[i] << YAML::Value << YAML::Flow << YAML::BeginSeq << p.x()
            << p.y() << p.z() << YAML::EndSeq;
      }
    }
    out << YAML::EndMap;
  }
  out << YAML::EndMap;
  std::ofstream file(path);
  if (!file) throw std::runtime_error(path + ": cannot write the model file");
  file << out.c_str() << "\n";
  if (!file) throw std::runtime_error(path + ": write failed");
}

}  // namespace mocap::formats
