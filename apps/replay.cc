#include "apps/replay.h"

#include <filesystem>
#include <fstream>
#include <stdexcept>

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "apps/live_pipeline.h"
#include "formats/calibration_file.h"
#include "formats/model_file.h"

namespace mocap::apps {
namespace {

nlohmann::json readJson(const std::filesystem::path& path) {
  std::ifstream f(path);
  if (!f) throw std::runtime_error(path.string() + ": cannot read");
  try {
    return nlohmann::json::parse(f);
  } catch (const nlohmann::json::exception& e) {
    throw std::runtime_error(path.string() + ": not valid JSON: " + e.what());
  }
}

}  // namespace

ReplaySummary replayTake(const ReplayOptions& options) {
  namespace fs = std::filesystem;
  const fs::path take_dir(options.take);
  ReplaySummary summary;
  // The centroids: every intact chunk, the damage named.
  formats::ReadOptions read;
  read.tolerate_damage = true;
  const formats::CentroidTake take = formats::readCentroidTake(options.take, read);
  summary.damage = take.damage;
  summary.truncated_tail = take.truncated_tail;
  if (take.file_version < 2 || take.sets.empty())
    throw formats::TakeError((take_dir / "centroids.bin").string() +
                             ": no frame sets recorded (a take from `mocap capture` holds them; calibration takes do not)");

  const fs::path pipeline_path = take_dir / "pipeline.json";
  PipelineConfig config;
  const nlohmann::json pj = readJson(pipeline_path);
  fromJson(pj, pipeline_path.string(), &config);
  if (pj.value("calibrated", false)) {
    const formats::RigCalibration calibration = formats::readCalibrationFile((take_dir / "calibration.yaml").string());
    for (const formats::TakeCamera& c : take.info.cameras) {
      const int i = calibration.cameraIndex(c.name);
      if (i < 0)
        throw formats::TakeError((take_dir / "calibration.yaml").string() + ": no camera named '" + c.name +
                                 "' (take.json lists it)");
      config.cameras.push_back(calibration.cameras[static_cast<std::size_t>(i)].model());
    }
  }
  const std::string recorded_model = pj.value("model", std::string());
  std::string model_path = options.model_path;
  if (model_path.empty() && !recorded_model.empty()) model_path = (take_dir / recorded_model).string();
  summary.model_as_recorded = options.model_path.empty();
  if (!model_path.empty()) {
    config.model = formats::readModelFile(model_path);
    config.model_path = model_path;
  }

  PipelineCore core(config);
  SetInput input;
  const std::size_t n = take.info.cameras.size();
  for (const formats::FrameSetRecord& set : take.sets) {
    input.sequence = set.set_sequence;
    input.key = set.key;
    input.camera_mask = set.camera_mask;
    input.centroids.assign(n, {});
    for (std::size_t r = set.first_record; r < set.first_record + set.record_count; ++r) {
      const formats::CentroidRecord& record = take.records[r];
      input.centroids[static_cast<std::size_t>(record.camera)] = record.centroids;
    }
    core.process(input);
    summary.partial_sets += (set.flags & formats::kSetPartial) != 0;
  }
  for (const formats::DroppedSetsRecord& d : take.dropped_sets) summary.dropped_sets += d.count;
  summary.sets = take.sets.size();
  summary.digest = core.digest();
  summary.markers_per_set = core.markersPerSet();
  for (const JointNow& j : core.finish())
    summary.joints.push_back(describe(j));

  const fs::path report_path = take_dir / "report.json";
  if (fs::exists(report_path)) {
    const nlohmann::json report = readJson(report_path);
    const std::string digest = report.contains("results_digest") && report["results_digest"].is_string()
                                   ? report["results_digest"].get<std::string>()
                                   : std::string();
    if (digest.size() != 16 || digest.find_first_not_of("0123456789abcdef") != std::string::npos)
      throw std::runtime_error(report_path.string() + ": field 'results_digest': expected 16 hex digits");
    summary.live_digest = std::stoull(digest, nullptr, 16);
    summary.live_digest_known = true;
  }
  const fs::path out = options.out.empty() ? take_dir / "replay" : fs::path(options.out);
  if (core.calibrated()) {
    fs::create_directories(out);
    summary.c3d_path = (out / "markers.c3d").string();
    formats::writeC3d(summary.c3d_path, core.c3d());
  }
  return summary;
}

}  // namespace mocap::apps
