#include "formats/truth_file.h"

#include <fstream>
#include <nlohmann/json.hpp>
#include <stdexcept>

namespace mocap::formats {
namespace {

using nlohmann::json;

[[noreturn]] void fail(const std::string& path, const std::string& field, const std::string& what) {
  throw std::runtime_error(path + ": " + field + ": " + what);
}

json vec(const Eigen::Vector3d& v) { return json::array({v.x(), v.y(), v.z()}); }

Eigen::Vector3d readVec(const json& j, const std::string& path, const std::string& field) {
  if (!j.is_array() || j.size() != 3) fail(path, field, "expected [x, y, z]");
  Eigen::Vector3d v;
  for (int i = 0; i < 3; ++i) {
    if (!j[i].is_number()) fail(path, field, "expected numbers");
    v(i) = j[i].get<double>();
  }
  return v;
}

const json& member(const json& j, const char* key, const std::string& path, const std::string& field) {
  if (!j.is_object() || !j.contains(key)) fail(path, field + "." + key, "missing");
  return j.at(key);
}

}  // namespace

int TruthFile::jointIndex(const std::string& name) const {
  for (std::size_t i = 0; i < joints.size(); ++i)
    if (joints[i].name == name) return static_cast<int>(i);
  return -1;
}

void writeTruthFile(const std::string& path, const TruthFile& truth) {
  json j;
  j["version"] = kTruthFileVersion;
  j["scenario"] = truth.scenario;
  j["seed"] = truth.seed;
  j["rate_hz"] = truth.rate_hz;
  j["noise_mm"] = truth.noise_mm;
  j["sta_mm"] = truth.sta_mm;
  j["segments"] = truth.segments;
  j["joints"] = json::array();
  for (const TruthJoint& t : truth.joints) {
    j["joints"].push_back({{"name", t.name}, {"type", t.type}, {"parent", t.parent}, {"child", t.child},
                           {"centre_in_parent_m", vec(t.centre_in_parent)}, {"centre_in_child_m", vec(t.centre_in_child)},
                           {"axis_in_parent", vec(t.axis_in_parent)}, {"axis_in_child", vec(t.axis_in_child)}});
  }
  json frames = json::array();
  for (const TruthFrame& f : truth.frames) {
    json bones = json::array();
    for (std::size_t b = 0; b < f.bone_rotation.size(); ++b) {
      json r = json::array();
      for (int row = 0; row < 3; ++row)
        for (int col = 0; col < 3; ++col) r.push_back(f.bone_rotation[b](row, col));
      bones.push_back({{"rotation", r}, {"translation_m", vec(f.bone_translation[b])}});
    }
    json joints = json::array();
    for (std::size_t k = 0; k < f.joint_centre_in_world.size(); ++k)
      joints.push_back({{"centre_m", vec(f.joint_centre_in_world[k])}, {"axis", vec(f.joint_axis_in_world[k])}});
    frames.push_back({{"frame", f.frame}, {"time_s", f.time_s}, {"bones", bones}, {"joints", joints}});
  }
  j["frames"] = std::move(frames);
  std::ofstream out(path);
  if (!out) throw std::runtime_error(path + ": cannot write the truth file");
  out << j.dump() << "\n";
  if (!out) throw std::runtime_error(path + ": write failed");
}

TruthFile readTruthFile(const std::string& path) {
  std::ifstream in(path);
  if (!in) throw std::runtime_error(path + ": cannot open the truth file");
  json j;
  try {
    in >> j;
  } catch (const json::exception& e) {
    throw std::runtime_error(path + ": not valid JSON: " + e.what());
  }
  TruthFile t;
  const json& version = member(j, "version", path, "(top level)");
  if (!version.is_number_integer() || version.get<int>() != kTruthFileVersion)
    fail(path, "version", "expected " + std::to_string(kTruthFileVersion));
  try {
    t.scenario = j.value("scenario", "");
    t.seed = j.value("seed", 0ull);
    t.rate_hz = member(j, "rate_hz", path, "(top level)").get<double>();
    t.noise_mm = j.value("noise_mm", 0.0);
    t.sta_mm = j.value("sta_mm", 0.0);
    t.segments = member(j, "segments", path, "(top level)").get<std::vector<std::string>>();
    const json& joints = member(j, "joints", path, "(top level)");
    if (!joints.is_array()) fail(path, "joints", "expected a list");
    for (std::size_t k = 0; k < joints.size(); ++k) {
      const std::string field = "joints[" + std::to_string(k) + "]";
      const json& jj = joints[k];
      TruthJoint tj;
      tj.name = member(jj, "name", path, field).get<std::string>();
      tj.type = member(jj, "type", path, field).get<std::string>();
      if (tj.type != "ball" && tj.type != "hinge") fail(path, field + ".type", "expected ball or hinge");
      tj.parent = member(jj, "parent", path, field).get<std::string>();
      tj.child = member(jj, "child", path, field).get<std::string>();
      tj.centre_in_parent = readVec(member(jj, "centre_in_parent_m", path, field), path, field + ".centre_in_parent_m");
      tj.centre_in_child = readVec(member(jj, "centre_in_child_m", path, field), path, field + ".centre_in_child_m");
      tj.axis_in_parent = readVec(member(jj, "axis_in_parent", path, field), path, field + ".axis_in_parent");
      tj.axis_in_child = readVec(member(jj, "axis_in_child", path, field), path, field + ".axis_in_child");
      t.joints.push_back(tj);
    }
    const json& frames = member(j, "frames", path, "(top level)");
    if (!frames.is_array()) fail(path, "frames", "expected a list");
    t.frames.reserve(frames.size());
    for (std::size_t k = 0; k < frames.size(); ++k) {
      const std::string field = "frames[" + std::to_string(k) + "]";
      const json& fj = frames[k];
      TruthFrame f;
      f.frame = member(fj, "frame", path, field).get<int>();
      f.time_s = member(fj, "time_s", path, field).get<double>();
      const json& bones = member(fj, "bones", path, field);
      if (!bones.is_array() || bones.size() != t.segments.size())
        fail(path, field + ".bones", "expected one pose per segment (" + std::to_string(t.segments.size()) + ")");
      for (const json& b : bones) {
        const json& r = member(b, "rotation", path, field + ".bones");
        if (!r.is_array() || r.size() != 9) fail(path, field + ".bones.rotation", "expected 9 numbers (row-major)");
        Eigen::Matrix3d m;
        for (int i = 0; i < 9; ++i) m(i / 3, i % 3) = r[i].get<double>();
        f.bone_rotation.push_back(m);
        f.bone_translation.push_back(readVec(member(b, "translation_m", path, field + ".bones"), path,
                                             field + ".bones.translation_m"));
      }
      const json& js = member(fj, "joints", path, field);
      if (!js.is_array() || js.size() != t.joints.size())
        fail(path, field + ".joints", "expected one entry per joint (" + std::to_string(t.joints.size()) + ")");
      for (const json& jj : js) {
        f.joint_centre_in_world.push_back(readVec(member(jj, "centre_m", path, field + ".joints"), path, field + ".joints.centre_m"));
        f.joint_axis_in_world.push_back(readVec(member(jj, "axis", path, field + ".joints"), path, field + ".joints.axis"));
      }
      t.frames.push_back(std::move(f));
    }
  } catch (const json::exception& e) {
    throw std::runtime_error(path + ": wrong type of value: " + e.what());
  }
  return t;
}

}  // namespace mocap::formats
