#include "apps/rig_capture.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <mutex>
#include <thread>

#include "acquisition/blob_detector.h"
#include "acquisition/image_mask.h"
#include "formats/calibration_file.h"
#include "formats/centroid_recording.h"
#include "formats/model_file.h"
#include "acquisition/capture_engine.h"
#include "apps/live_pipeline.h"

#include <fmt/format.h>
#include <nlohmann/json.hpp>
#include <unistd.h>

#include <cstdio>
#include <fstream>

namespace mocap::apps {

namespace {

std::string who(const formats::Rig& rig, std::size_t index) {
  const formats::RigCamera& c = rig.cameras[index];
  return rig.path + ": camera " + std::to_string(index) + " (" + c.name + ", " + c.deviceId() + ")";
}

// "sim:cam7" -> 7; -1 for anything else.
int simCameraIndex(const std::string& id) {
  if (id.rfind("cam", 0) != 0 || id.size() == 3) return -1;
  int n = 0;
  for (std::size_t i = 3; i < id.size(); ++i) {
    if (id[i] < '0' || id[i] > '9' || n > 1000) return -1;
    n = n * 10 + (id[i] - '0');
  }
  return n;
}

}  // namespace

sim::SimRigOptions simOptionsForRig(const formats::Rig& rig) {
  sim::SimRigOptions options;
  int highest = -1;
  for (const formats::RigCamera& c : rig.cameras)
    if (c.backend == "sim") highest = std::max(highest, simCameraIndex(c.id));
  options.rig.cameras = std::max(2, highest + 1);
  options.trigger_rate_hz = rig.trigger.rate_hz;
  options.pacing = sim::Pacing::Offline;
  return options;
}

OpenedRig openRig(const drivers::CameraManager& manager, const formats::Rig& rig) {
  OpenedRig opened;
  for (std::size_t i = 0; i < rig.cameras.size(); ++i) {
    const formats::RigCamera& rc = rig.cameras[i];
    std::string error;
    auto camera = manager.open(rc.deviceId(), &error);
    if (!camera) throw formats::RigFileError(who(rig, i) + ": cannot open it: " + error);
    drivers::CameraConfiguration config = formats::rigConfiguration(rig, rc, camera->defaultConfiguration());
    const drivers::ValidationResult v = camera->validate(&config);
    if (v.status == drivers::ValidationStatus::Invalid) {
      std::string fields;
      for (const std::string& m : v.messages) fields += "\n  field '" + formats::rigFieldOf(m) + "': " + m;
      throw formats::RigFileError(who(rig, i) + ": invalid settings:" + fields);
    }
    for (const std::string& m : v.messages) {
      const std::string w = who(rig, i) + ": field '" + formats::rigFieldOf(m) + "' adjusted: " + m;
      spdlog::warn("{}", w);
      opened.warnings.push_back(w);
    }
    if (!camera->configure(config, &error)) throw formats::RigFileError(who(rig, i) + ": " + error);
    opened.cameras.push_back(std::move(camera));
  }
  return opened;
}

namespace {

std::string hex64(std::uint64_t v) {
  char text[17];
  std::snprintf(text, sizeof text, "%016llx", static_cast<unsigned long long>(v));
  return text;
}

// Writes PATH.tmp and renames it over PATH: a kill leaves the old file or none.
void writeJsonAtomic(const std::filesystem::path& path, const nlohmann::json& j) {
  const std::filesystem::path tmp = path.string() + ".tmp";
  {
    std::ofstream f(tmp);
    if (!f) throw std::runtime_error(tmp.string() + ": cannot write");
    f << j.dump(2) << "\n";
    f.close();
    if (!f) throw std::runtime_error(tmp.string() + ": write failed");
  }
  std::filesystem::rename(tmp, path);
}

std::string statusLine(double t, double seconds, const acquisition::EngineStats& e, const LiveStatus& p,
                       double fps) {
  std::uint64_t device_dropped = 0;
  int away = 0;
  for (const acquisition::CameraEngineStats& c : e.cameras) {
    device_dropped += c.device.dropped;
    away += !c.connected;
  }
  std::string line = fmt::format("{:5.1f}/{:.0f} s {:6.1f} fps | sets {} dropped {} partial {} | frames lost {}{} | "
                                 "markers {:.1f} | latency p50 {:.1f} p99 {:.1f} ms",
                                 t, seconds, fps, p.sets, p.dropped_sets, p.partial_sets, device_dropped,
                                 away ? fmt::format(" ({} away)", away) : "", p.markers_per_set, p.latency_p50_ms,
                                 p.latency_p99_ms);
  for (const JointNow& j : p.joints) {
    if (!j.determined) {
      line += fmt::format(" | {} ?", j.name);
      continue;
    }
    line += fmt::format(" | {} ({:.0f},{:.0f},{:.0f}) mm gap {:.1f}{}", j.name, 1e3 * j.centre_in_parent.x(),
                        1e3 * j.centre_in_parent.y(), 1e3 * j.centre_in_parent.z(), j.rms_gap_mm,
                        j.converged ? " ok" : "");
  }
  return line;
}

}  // namespace

formats::Rig simulatedRig(int cameras, double fps) {
  formats::Rig rig;
  rig.name = "simulated rig";
  rig.trigger.source = drivers::TriggerMode::Hardware;
  rig.trigger.rate_hz = fps;
  for (int c = 0; c < cameras; ++c) {
    formats::RigCamera camera;
    camera.name = "cam" + std::to_string(c);
    camera.backend = "sim";
    camera.id = "cam" + std::to_string(c);
    camera.settings.exposure_us = std::min(500.0, 0.5e6 / fps);
    rig.cameras.push_back(camera);
  }
  return rig;
}

formats::RigCalibration trueCalibration(const sim::SimRig& rig) {
  formats::RigCalibration calibration;
  calibration.world_frame = "floor";
  for (const CameraModel& m : rig.cameras()) {
    formats::CameraCalibration c;
    c.name = m.name();
    c.backend_id = "sim:" + m.name();
    c.intrinsics = m.intrinsics();
    c.has_extrinsics = true;
    c.cam_from_world = m.camFromWorld();
    calibration.cameras.push_back(c);
  }
  return calibration;
}

CaptureSummary captureFromRig(const drivers::CameraManager& manager, const formats::Rig& rig,
                              const CaptureOptions& options) {
  namespace fs = std::filesystem;
  if (!(options.seconds > 0) || !std::isfinite(options.seconds))
    throw std::invalid_argument("capture: --seconds must be > 0");
  if (options.out.empty()) throw std::invalid_argument("capture: --out: the take folder is required");
  const auto wall_start = std::chrono::steady_clock::now();

  // The calibration first: a rig file that names one must have it right.
  CaptureSummary summary;
  formats::RigCalibration calibration;
  std::string calibration_path = rig.calibrationPath();
  if (options.calibration) {
    calibration = *options.calibration;
    summary.calibrated = true;
  } else if (!calibration_path.empty()) {
    if (fs::exists(calibration_path)) {
      calibration = formats::readCalibrationFile(calibration_path);
      summary.calibrated = true;
    } else {
      const std::string w = rig.path + ": field 'calibration': " + calibration_path +
                            " does not exist yet; the take is recorded uncalibrated (2D only)";
      spdlog::warn("{}", w);
      summary.warnings.push_back(w);
    }
  }
  if (summary.calibrated)
    for (std::size_t i = 0; i < rig.cameras.size(); ++i)
      if (calibration.cameraIndex(rig.cameras[i].name) < 0)
        throw formats::RigFileError(who(rig, i) + ": field 'name': the calibration " +
                                    (calibration_path.empty() ? std::string("in use") : calibration_path) +
                                    " has no camera of that name");
  std::optional<formats::SubjectModel> model = options.model;
  if (!options.model_path.empty()) model = formats::readModelFile(options.model_path);

  OpenedRig opened = openRig(manager, rig);
  summary.warnings.insert(summary.warnings.end(), opened.warnings.begin(), opened.warnings.end());
  auto& cameras = opened.cameras;
  const std::size_t n = cameras.size();

  formats::TakeInfo info;
  info.kind = "capture";
  info.frame_rate_hz = rig.trigger.rate_hz;
  for (std::size_t i = 0; i < n; ++i) {
    const drivers::CameraConfiguration& c = cameras[i]->configuration();
    info.cameras.push_back({rig.cameras[i].name, cameras[i]->info().id, c.roi.width, c.roi.height});
  }

  // The pipeline: cameras in the rig file's order.
  PipelineConfig config;
  config.frame_rate_hz = rig.trigger.rate_hz;
  config.marker_diameter_m = options.marker_diameter_m;
  if (options.volume_in_world) config.volume_in_world = *options.volume_in_world;
  std::vector<ImageMask> masks(n);
  if (summary.calibrated) {
    for (std::size_t i = 0; i < n; ++i) {
      const formats::CameraCalibration& cc =
          calibration.cameras[static_cast<std::size_t>(calibration.cameraIndex(rig.cameras[i].name))];
      if (!cc.has_extrinsics)
        throw formats::RigFileError(who(rig, i) + ": the calibration has no extrinsics for it (run mocap calibrate wand)");
      config.cameras.push_back(cc.model());
      masks[i] = cc.mask;
    }
  }
  if (model) {
    config.model = model;
    config.model_path = options.model_path.empty() ? "the simulated subject's model" : options.model_path;
  }
  acquisition::CaptureEngineOptions engine_options;
  engine_options.grouping = options.grouping;
  for (const auto& c : cameras)
    if (c->configuration().trigger_mode == drivers::TriggerMode::FreeRun)
      engine_options.grouping = acquisition::Grouping::Timestamp;
  engine_options.frame_rate_hz = rig.trigger.rate_hz;
  engine_options.masks = masks;
  engine_options.estimate_clocks = !options.offline_source;
  engine_options.wait_for_pipeline = options.offline_source;
  if (options.offline_source) engine_options.grouping = acquisition::Grouping::TriggerSequence;
  engine_options.max_sets = static_cast<std::uint64_t>(std::max(1LL, std::llround(options.seconds * rig.trigger.rate_hz)));

  // Nothing is written until every refusal has been checked: a folder that holds a
  // take is refused by the writer (whatever --force says), and copies of the rig and
  // calibration files are only replaced with --force.
  const fs::path out(options.out);
  const fs::path rig_copy_path = out / "rig.yaml";
  const fs::path calibration_copy_path = out / "calibration.yaml";
  if (!options.force)
    for (const fs::path& p : {rig_copy_path, calibration_copy_path})
      if (fs::exists(p))
        throw formats::RigFileError(p.string() + ": exists already (--force replaces it when the folder holds no take)");
  fs::create_directories(out);
  formats::CentroidRecordingWriter writer(options.out, info);  // refuses a folder that holds a take

  // The take keeps what it was recorded with: the rig file (pointing at the copy of
  // the calibration beside it), the calibration, the model and the pipeline's settings.
  formats::Rig rig_copy = rig;
  rig_copy.calibration = summary.calibrated ? "calibration.yaml" : "";
  formats::writeRigFile(rig_copy_path.string(), rig_copy, options.force);
  if (summary.calibrated) formats::writeCalibrationFile(calibration_copy_path.string(), calibration, options.force);
  if (model) formats::writeModelFile((out / "model.yaml").string(), *model);
  nlohmann::json pipeline_json = toJson(config);
  pipeline_json["format"] = "mocaprig-pipeline";
  pipeline_json["version"] = 1;
  pipeline_json["grouping"] = std::string(acquisition::toString(engine_options.grouping));
  pipeline_json["calibrated"] = summary.calibrated;
  pipeline_json["model"] = model ? "model.yaml" : "";
  writeJsonAtomic(out / "pipeline.json", pipeline_json);
  std::unique_ptr<formats::RawFrameWriter> raw;
  if (options.raw) raw = std::make_unique<formats::RawFrameWriter>(options.out, static_cast<int>(n));

  LivePipeline pipeline(config, &writer, raw.get());
  std::vector<drivers::Camera*> pointers;
  for (auto& c : cameras) pointers.push_back(c.get());
  acquisition::CaptureEngine engine(pointers, engine_options, &pipeline);
  std::string error;
  if (!engine.start(&error)) throw formats::RigFileError(rig.path + ": cannot start the capture: " + error);
  const auto capture_start = std::chrono::steady_clock::now();
  const bool tty = options.status_line && ::isatty(2);
  auto last_print = capture_start - std::chrono::seconds(10);
  std::uint64_t last_sets = 0;
  auto last_rate_time = capture_start;
  double fps = 0;
  for (;;) {
    // 20 ms: a chunk waits at most that long past its 50 ms before it is written.
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
    pipeline.tick();
    const auto now = std::chrono::steady_clock::now();
    const double t = std::chrono::duration<double>(now - capture_start).count();
    const LiveStatus status = pipeline.status();
    if (now - last_rate_time >= std::chrono::milliseconds(500)) {
      fps = static_cast<double>(status.sets + status.dropped_sets - last_sets) /
            std::chrono::duration<double>(now - last_rate_time).count();
      last_sets = status.sets + status.dropped_sets;
      last_rate_time = now;
    }
    // One line: refreshed in place on a terminal, once a second into a log.
    if (options.status_line && now - last_print >= (tty ? std::chrono::milliseconds(250) : std::chrono::seconds(1))) {
      last_print = now;
      const std::string line = statusLine(t, options.seconds, engine.stats(), status, fps);
      if (tty)
        std::fprintf(stderr, "\r%s\x1b[K", line.c_str());
      else
        std::fprintf(stderr, "%s\n", line.c_str());
    }
    if (engine.failed()) break;
    if (engine.finished()) {
      // Every set is closed; the last ones are written now, not at the next tick.
      for (auto waited = std::chrono::steady_clock::now(); std::chrono::steady_clock::now() - waited < std::chrono::seconds(1);) {
        const LiveStatus st = pipeline.status();
        if (st.sets + st.dropped_sets >= engine.stats().sets) break;
        std::this_thread::sleep_for(std::chrono::milliseconds(1));
      }
      pipeline.flush();
      break;
    }
    // Cameras that stopped delivering: the take ends anyway, a little after its time
    // (an offline source may run slower than real time, within reason).
    if (t >= (options.offline_source ? 10.0 * options.seconds + 10.0 : options.seconds + 2.0)) {
      spdlog::warn("capture: {} of {} frame sets after {:.1f} s; stopping", status.sets + status.dropped_sets,
                   engine_options.max_sets, t);
      break;
    }
  }
  const bool ok = engine.stop();
  if (tty) std::fprintf(stderr, "\n");
  if (!ok) throw std::runtime_error(options.out + ": the pipeline failed: " + engine.error());
  writer.close();
  if (raw) raw->close();

  // The end of the take: the 3D markers as C3D and the report.
  const std::vector<JointNow> joints = pipeline.core().finish();
  if (pipeline.core().calibrated()) formats::writeC3d((out / "markers.c3d").string(), pipeline.core().c3d());
  const acquisition::EngineStats stats = engine.stats();
  const LiveStatus status = pipeline.status();
  nlohmann::json report;
  report["format"] = "mocaprig-take-report";
  report["version"] = 1;
  report["sets"] = status.sets;
  report["dropped_sets"] = status.dropped_sets;
  report["partial_sets"] = status.partial_sets;
  report["markers_per_set"] = pipeline.core().markersPerSet();
  report["results_digest"] = hex64(pipeline.core().digest());
  report["latency"] = pipeline.latencyReport();
  report["cameras"] = nlohmann::json::array();
  summary.sets = status.sets;
  summary.dropped_sets = status.dropped_sets;
  summary.partial_sets = status.partial_sets;
  summary.markers_per_set = pipeline.core().markersPerSet();
  summary.digest = pipeline.core().digest();
  const nlohmann::json latency = pipeline.latencyReport();
  summary.latency_p50_ms = latency["from_exposure"]["fitted"]["p50_ms"].get<double>();
  summary.latency_p99_ms = latency["from_exposure"]["fitted"]["p99_ms"].get<double>();
  summary.latency_max_ms = latency["from_exposure"]["fitted"]["max_ms"].get<double>();
  for (std::size_t i = 0; i < n; ++i) {
    const acquisition::CameraEngineStats& c = stats.cameras[i];
    CameraCaptureSummary cs;
    cs.name = rig.cameras[i].name;
    cs.id = cameras[i]->info().id;
    cs.frames = c.frames;
    cs.bad_frames = c.device.incomplete;
    cs.dropped = c.device.dropped;
    cs.missing = c.missing;
    cs.in_dropped_sets = c.in_dropped_sets;
    cs.late = c.late + c.unaligned;
    cs.implausible = c.implausible;
    cs.disconnects = c.disconnects;
    cs.clock_drift_ppm = c.clock.drift_ppm;
    summary.cameras.push_back(cs);
    report["cameras"].push_back({{"name", cs.name},
                                 {"id", cs.id},
                                 {"frames_in_sets", c.frames},
                                 {"frames_delivered", c.device.delivered},
                                 {"incomplete", c.device.incomplete},
                                 {"dropped_by_device", c.device.dropped},
                                 {"underruns", c.device.underruns},
                                 {"missing_from_sets", c.missing},
                                 {"in_dropped_sets", c.in_dropped_sets},
                                 {"late", c.late},
                                 {"after_end", c.after_end},
                                 {"unaligned", c.unaligned},
                                 {"implausible_timestamps", c.implausible},
                                 {"clock_warmup_frames", c.sync_frames},
                                 {"disconnects", c.disconnects},
                                 {"rekeys", c.rekeys},
                                 {"clock", {{"valid", c.clock.valid},
                                            {"drift_ppm", c.clock.drift_ppm},
                                            {"drift_fitted", c.clock.drift_fitted},
                                            {"offset_ns", c.clock.offset_ns},
                                            {"latency_mean_ms", c.clock.latency_mean_ns / 1e6},
                                            {"resets", c.clock.resets}}}});
  }
  report["joints"] = nlohmann::json::array();
  for (const JointNow& j : joints) {
    nlohmann::json o{{"name", j.name}, {"type", j.type}, {"determined", j.determined}, {"converged", j.converged}};
    if (j.determined) {
      o["centre_in_parent_mm"] = {1e3 * j.centre_in_parent.x(), 1e3 * j.centre_in_parent.y(), 1e3 * j.centre_in_parent.z()};
      o["parent"] = j.parent;
      o["rms_gap_mm"] = j.rms_gap_mm;
      o["range_of_motion_deg"] = j.range_of_motion_deg;
    } else {
      o["why"] = j.error;
    }
    report["joints"].push_back(o);
    summary.joints.push_back(describe(j));
  }
  summary.wall_seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - wall_start).count();
  report["wall_seconds"] = summary.wall_seconds;
  writeJsonAtomic(out / "report.json", report);
  return summary;
}

}  // namespace mocap::apps
