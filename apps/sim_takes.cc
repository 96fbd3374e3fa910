#include "apps/sim_takes.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <stdexcept>

#include "acquisition/blob_detector.h"

namespace mocap::apps {

std::vector<std::unique_ptr<drivers::Camera>> openTriggeredCameras(drivers::CameraManager* manager, double fps,
                                                                  int buffers) {
  std::string error;
  std::vector<std::unique_ptr<drivers::Camera>> cameras;
  for (const drivers::CameraInfo& info : manager->enumerate()) {
    auto camera = manager->open(info.id, &error);
    if (!camera) throw std::runtime_error(error);
    drivers::CameraConfiguration config = camera->defaultConfiguration();
    config.trigger_mode = drivers::TriggerMode::Hardware;
    config.frame_rate_hz = fps;
    config.exposure_us = std::min(500.0, 0.5e6 / fps);
    config.buffer_count = buffers;
    const drivers::ValidationResult v = camera->validate(&config);
    if (v.status == drivers::ValidationStatus::Invalid) throw std::runtime_error(info.id + ": " + v.summary());
    if (!camera->configure(config, &error)) throw std::runtime_error(error);
    cameras.push_back(std::move(camera));
  }
  return cameras;
}

std::string scenarioForTake(const std::string& kind) {
  if (kind == "mask") return "empty";
  if (kind == "wand") return "wand";
  if (kind == "floor") return "lframe";
  return kind;
}

std::string freshTakeDir(const std::string& parent, const std::string& kind) {
  for (int i = 1;; ++i) {
    const std::string name = kind + "-take" + (i == 1 ? "" : "-" + std::to_string(i));
    const std::filesystem::path p = std::filesystem::path(parent) / name;
    if (!std::filesystem::exists(p)) return p.string();
  }
}

SimTakeSummary recordSimTake(sim::SimRigOptions rig_options, const std::string& kind, double seconds,
                             const std::string& take_dir, const std::vector<ImageMask>& masks) {
  if (!(seconds > 0) || !std::isfinite(seconds)) throw std::invalid_argument("recordSimTake: seconds must be > 0");
  rig_options.scenario = scenarioForTake(kind);
  rig_options.pacing = sim::Pacing::Offline;
  rig_options.subject.duration_hint_s = std::max(1.0, seconds);
  auto rig = std::make_shared<sim::SimRig>(rig_options);
  drivers::CameraManager manager;
  manager.addBackend(std::make_unique<sim::SimBackend>(rig));
  auto cameras = openTriggeredCameras(&manager, rig_options.trigger_rate_hz);
  const std::size_t n = cameras.size();
  if (!masks.empty() && masks.size() != n)
    throw std::invalid_argument("recordSimTake: " + std::to_string(masks.size()) + " masks for " +
                                std::to_string(n) + " cameras");

  formats::TakeInfo info;
  info.kind = kind;
  info.frame_rate_hz = rig_options.trigger_rate_hz;
  for (const auto& camera : cameras) {
    const CameraModel& model = rig->cameras()[info.cameras.size()];
    info.cameras.push_back({model.name(), camera->info().id, model.intrinsics().width, model.intrinsics().height});
  }
  std::filesystem::create_directories(take_dir);
  formats::CentroidRecordingWriter writer(take_dir, info);

  std::vector<BlobDetector> detectors;
  for (const auto& camera : cameras) {
    BlobDetectorOptions o = defaultBlobOptions(camera->configuration().pixel_format);
    o.min_intensity_roundness = 0.75;  // merged pairs give centroids between markers (demo.cc)
    detectors.emplace_back(o);
  }
  std::string error;
  for (auto& camera : cameras)
    if (!camera->start(&error)) throw std::runtime_error(error);

  SimTakeSummary summary;
  summary.triggers = static_cast<std::uint64_t>(std::llround(seconds * rig_options.trigger_rate_hz));
  std::vector<Blob> blobs;
  formats::CentroidRecord record;
  for (std::size_t c = 0; c < n; ++c) {
    record.camera = static_cast<int>(c);
    // Offline pacing: each camera delivers its triggers in order; a dropped frame
    // simply never arrives, a disconnected camera stops delivering.
    while (true) {
      drivers::FrameBuffer* buffer = cameras[c]->waitFrame(std::chrono::seconds(2));
      if (!buffer) break;
      const drivers::FrameMetadata& meta = buffer->metadata();
      if (meta.trigger_sequence >= summary.triggers) {
        cameras[c]->release(buffer);
        break;
      }
      record.status = static_cast<std::uint8_t>(meta.status);
      record.frame_id = meta.frame_id;
      record.trigger_sequence = meta.trigger_sequence;
      record.device_timestamp_ns = meta.device_timestamp_ns;
      record.host_timestamp_ns = meta.host_timestamp_ns;
      record.centroids.clear();
      if (meta.status == drivers::FrameStatus::Success) {
        detectors[c].detect(buffer->image(), &blobs);
        if (!masks.empty()) summary.masked += removeMaskedBlobs(masks[c], &blobs);
        for (const Blob& b : blobs)
          record.centroids.push_back({b.x, b.y, static_cast<float>(b.area_px), static_cast<float>(b.intensity)});
      } else {
        ++summary.bad_frames;
      }
      cameras[c]->release(buffer);
      writer.write(record);
      ++summary.records;
      summary.centroids += record.centroids.size();
    }
    cameras[c]->stop();
  }
  writer.close();
  return summary;
}

}  // namespace mocap::apps
