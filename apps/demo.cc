#include "apps/demo.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <chrono>
#include <deque>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <iomanip>
#include <limits>
#include <nlohmann/json.hpp>
#include <span>
#include <stdexcept>

#include "acquisition/blob_detector.h"
#include "apps/calibrate.h"
#include "apps/calibration_report.h"
#include "apps/sim_takes.h"
#include "apps/subject_model.h"
#include "drivers/camera_manager.h"
#include "formats/model_file.h"
#include "triangulation/marker_predictor.h"
#include "triangulation/reconstruction.h"
#include "triangulation/rig_alignment.h"
#include "triangulation/tracker.h"

namespace mocap::apps {
namespace {

using Clock = std::chrono::steady_clock;

double msSince(Clock::time_point start) {
  return std::chrono::duration<double, std::milli>(Clock::now() - start).count();
}

// One camera's next frame, held until its frame set is processed.
struct Head {
  drivers::FrameBuffer* buffer = nullptr;
};

// The rig calibrated as a user would: a mask take with the volume empty, a wand
// wave, an L-frame on the floor, each recorded from the simulated cameras and
// detected like any take. Scoring only: the result is compared with the truth.
struct RigCalibrationRun {
  std::vector<CameraModel> cameras;  // floor frame
  std::vector<ImageMask> masks;      // per camera
  Eigen::Isometry3d frame_from_world = Eigen::Isometry3d::Identity();  // the truth's world -> calibrated world
  DemoCalibration figures;
};

RigCalibrationRun calibrateSimulatedRig(const sim::SimRigOptions& capture_options, const DemoOptions& options,
                                        const sim::SimRig& truth_rig) {
  const auto start = Clock::now();
  RigCalibrationRun run;
  sim::SimRigOptions rig_options = capture_options;
  rig_options.faults = {};
  rig_options.trigger_rate_hz = options.calibration_fps;
  rig_options.subject = {};  // the calibration objects are rigid: no artefact, no noise
  rig_options.subject.marker_diameter_m = capture_options.subject.marker_diameter_m;
  const std::filesystem::path takes = std::filesystem::path(options.out_dir) / "takes";
  std::filesystem::remove_all(takes);
  std::filesystem::create_directories(takes);

  recordSimTake(rig_options, "mask", 0.5, (takes / "mask").string());
  const std::vector<formats::CameraMask> masks = masksFromTake(formats::readCentroidTake((takes / "mask").string()));
  for (const formats::CameraMask& m : masks) {
    run.masks.push_back(m.mask);
    run.figures.masked_regions += static_cast<int>(m.mask.discs.size());
  }
  formats::writeMaskFile((std::filesystem::path(options.out_dir) / "masks.yaml").string(), masks, true);

  recordSimTake(rig_options, "wand", options.wand_seconds, (takes / "wand").string(), run.masks);
  const formats::CentroidTake wand_take = formats::readCentroidTake((takes / "wand").string());
  std::vector<CameraModel> initial;
  for (const formats::TakeCamera& tc : wand_take.info.cameras) {
    // The simulator's nominal lens as the starting point (no board calibration):
    // the adjustment refines focal length, principal point and all distortion.
    initial.emplace_back(tc.name, nominalLens(tc.width, tc.height, rig_options.rig.focal_length_px),
                         Eigen::Isometry3d::Identity());
  }
  WandCalibrationOptions wand_options;
  setRefinement("all", &wand_options);
  const WandCalibrationResult wand = calibrateWand(wandFramesFromTake(wand_take), initial, wand_options);
  formats::RigCalibration calibration = rigCalibrationFrom(wand, wand_take, masks, wand_options.wand.length_m);

  recordSimTake(rig_options, "floor", 2.0, (takes / "floor").string(), run.masks);
  const formats::CentroidTake floor_take = formats::readCentroidTake((takes / "floor").string());
  LFrameSpec lframe;
  lframe.marker_diameter_m = capture_options.subject.marker_diameter_m;
  const FloorResult floor =
      estimateFloor(reconstructTake(floor_take, calibration.models(), {}, lframe.marker_diameter_m), lframe);
  applyFloorTo(&calibration, floor);
  formats::writeCalibrationFile((std::filesystem::path(options.out_dir) / "calibration.yaml").string(), calibration,
                                true);
  run.cameras = calibration.models();
  CalibrationReportInput report;
  report.wand = &wand;
  report.floor = &floor;
  report.cameras = run.cameras;
  report.world_frame = calibration.world_frame;
  report.wand_length_m = wand_options.wand.length_m;
  report.volume = Eigen::AlignedBox3d(rig_options.rig.volume_min_in_world, rig_options.rig.volume_max_in_world);
  writeCalibrationReport(report, (std::filesystem::path(options.out_dir) / "calibration-report").string());

  // Truth: the L-frame the floor take showed defines the calibrated world.
  sim::SubjectOptions lframe_options;
  lframe_options.marker_diameter_m = capture_options.subject.marker_diameter_m;
  const Eigen::Isometry3d world_from_lframe = sim::makeLFrame(lframe_options)->sample(0.0).bones[0].world_from_segment;
  run.frame_from_world = world_from_lframe.inverse();
  std::vector<CameraModel> truth_in_frame;
  for (const CameraModel& c : truth_rig.cameras())
    truth_in_frame.emplace_back(c.name(), c.intrinsics(), c.camFromWorld() * world_from_lframe);
  const RigComparison in_place = compareRigsInPlace(run.cameras, truth_in_frame);
  Eigen::Vector3d z_true = Eigen::Vector3d::Zero();
  for (std::size_t c = 0; c < run.cameras.size(); ++c)
    z_true += truth_in_frame[c].camFromWorld().linear().transpose() * run.cameras[c].camFromWorld().linear() *
              Eigen::Vector3d::UnitZ();
  // Where the estimated floor origin is, in the true L-frame's frame (cam c maps it
  // to the same camera coordinates in both).
  Eigen::Vector3d origin = Eigen::Vector3d::Zero();
  for (std::size_t c = 0; c < run.cameras.size(); ++c)
    origin += truth_in_frame[c].camFromWorld().inverse() * run.cameras[c].camFromWorld() * Eigen::Vector3d::Zero();
  origin /= static_cast<double>(run.cameras.size());
  DemoCalibration& f = run.figures;
  f.estimated = true;
  f.reprojection_rms_px = wand.reprojection_rms_px;
  f.wand_length_sd_mm = 1e3 * wand.wand_length_sd_m;
  f.wand_length_mean_mm = 1e3 * wand.wand_length_mean_m;
  f.camera_centre_error_mm_max = 1e3 * in_place.max_centre_error_m;
  f.camera_rotation_error_deg_max = in_place.max_rotation_error_deg;
  f.floor_tilt_deg = std::acos(std::clamp(z_true.normalized().z(), -1.0, 1.0)) * 180.0 / M_PI;
  f.floor_origin_error_mm = 1e3 * origin.norm();
  f.wand_frames = wand.frames_used;
  f.seconds = msSince(start) / 1e3;
  spdlog::info("demo: calibrated {} cameras from {} wand frames: RMS {:.3f} px, wand {:.2f} +- {:.3f} mm, "
               "centres within {:.2f} mm, floor tilt {:.4f} deg ({:.1f} s)",
               run.cameras.size(), f.wand_frames, f.reprojection_rms_px, f.wand_length_mean_mm, f.wand_length_sd_mm,
               f.camera_centre_error_mm_max, f.floor_tilt_deg, f.seconds);
  return run;
}

}  // namespace

bool DemoOptions::IsValid(std::string* error) const {
  if (scenario != "arm" && scenario != "leg" && scenario != "wand") {
    *error = "--scenario: expected arm, leg or wand, got '" + scenario + "'";
    return false;
  }
  if (cameras < 2) {
    *error = "--cameras: " + std::to_string(cameras) +
             " is too few: a marker's 3D position needs rays from at least two cameras "
             "(one camera only gives a direction, not a depth); use 2..16";
    return false;
  }
  if (cameras > 16) {
    *error = "--cameras: expected 2..16, got " + std::to_string(cameras);
    return false;
  }
  if (!(seconds > 0 && seconds <= 3600)) {
    *error = "--seconds: expected (0, 3600], got " + std::to_string(seconds);
    return false;
  }
  if (!(fps >= 1 && fps <= 1000)) {
    *error = "--fps: expected 1..1000, got " + std::to_string(fps);
    return false;
  }
  if (!(sta_mm >= 0 && sta_mm <= 50)) {
    *error = "--sta-mm: expected 0..50, got " + std::to_string(sta_mm);
    return false;
  }
  if (!(wand_seconds >= 5 && wand_seconds <= 600)) {
    *error = "--wand-seconds: expected 5..600 (the wand must visit the volume), got " + std::to_string(wand_seconds);
    return false;
  }
  if (!(calibration_fps >= 10 && calibration_fps <= 1000)) {
    *error = "calibration_fps: expected 10..1000, got " + std::to_string(calibration_fps);
    return false;
  }
  return faults.IsValid(error);
}

DemoSummary runDemo(const DemoOptions& options, const ProgressFn& progress) {
  std::string error;
  if (!options.IsValid(&error)) throw std::invalid_argument(error);
  const auto wall_start = Clock::now();

  sim::SimRigOptions rig_options;
  rig_options.rig.cameras = options.cameras;
  rig_options.scenario = options.scenario;
  rig_options.trigger_rate_hz = options.fps;
  rig_options.seed = options.seed;
  rig_options.pacing = options.realtime ? sim::Pacing::Realtime : sim::Pacing::Offline;
  rig_options.subject.dense = options.dense;
  rig_options.subject.sta_rms_m = options.sta_mm / 1000.0;
  // The soft-tissue model normalises its amplitude over the capture; it needs at
  // least a second of motion to do so, so short demos use that second.
  rig_options.subject.duration_hint_s = std::max(1.0, options.seconds);
  rig_options.faults = options.faults;
  auto rig = std::make_shared<sim::SimRig>(rig_options);
  RigCalibrationRun calibration;
  calibration.cameras = rig->cameras();
  calibration.masks.resize(rig->cameras().size());
  if (!options.true_calibration) calibration = calibrateSimulatedRig(rig_options, options, *rig);
  // Scoring: the truth in the calibrated world.
  const Eigen::Isometry3d& frame_from_world = calibration.frame_from_world;

  // The subject's model file is the labeller's only knowledge of the subject.
  std::filesystem::create_directories(options.out_dir);
  const std::string model_path = (std::filesystem::path(options.out_dir) / "model.yaml").string();
  formats::writeModelFile(model_path, modelFromSubject(rig->subject()));
  const formats::SubjectModel model = formats::readModelFile(model_path);
  const MarkerTemplate marker_template = templateFromModel(model, model_path);
  // Scoring only: template label index -> the simulator's marker index.
  const std::vector<int> label_to_truth = labelToSubjectIndex(marker_template, rig->subject());

  drivers::CameraManager manager;
  manager.addBackend(std::make_unique<sim::SimBackend>(rig));
  std::vector<std::unique_ptr<drivers::Camera>> cameras = openTriggeredCameras(&manager, options.fps);
  const std::size_t n = cameras.size();
  std::vector<BlobDetector> detectors;
  for (std::size_t c = 0; c < n; ++c) {
    BlobDetectorOptions blob_options = defaultBlobOptions(cameras[c]->configuration().pixel_format);
    // Two markers merged too closely to be split give one centroid between them,
    // which pairs with either marker's other view into a point millimetres off;
    // drop such blobs (one spot scores > 0.85). Arm: 99.6 % -> 99.9 % of markers
    // reconstructed, 3D RMS 0.42 -> 0.22 mm.
    blob_options.min_intensity_roundness = 0.75;
    detectors.emplace_back(blob_options);
  }

  ReconstructionOptions reconstruction_options;
  reconstruction_options.marker_diameter_m = rig_options.subject.marker_diameter_m;
  // Centroids of the simulated 2-3 px spots are good to ~0.05 px; a tight epipolar
  // band keeps two-view markers from looking ambiguous.
  reconstruction_options.epipolar_tolerance_px = 0.35;
  // The gates' noise is that of the markers of three or more views, mostly lone
  // spots (~0.02 px); a two-view marker is often one whose spot had a neighbour
  // (split or biased, 0.05-0.15 px), so its gate is wider than the library's.
  // Arm: 99.0 % -> 99.6 % reconstructed, ghosts 0.10 -> 0.20 %.
  reconstruction_options.two_view_rms_gate = 6.0;
  // The capture volume, padded: subjects reach a little beyond it.
  // In the calibrated world, which differs from the simulator's by the L-frame's
  // placement (a few degrees and centimetres): its box around the transformed one.
  Eigen::AlignedBox3d volume;
  for (int corner = 0; corner < 8; ++corner)
    volume.extend(
        frame_from_world * Eigen::AlignedBox3d(rig_options.rig.volume_min_in_world - Eigen::Vector3d(0.5, 0.5, 0.1),
                                               rig_options.rig.volume_max_in_world + Eigen::Vector3d(0.5, 0.5, 0.5))
                               .corner(static_cast<Eigen::AlignedBox3d::CornerType>(corner)));
  reconstruction_options.volume_in_world = volume;
  Reconstructor reconstructor(calibration.cameras, reconstruction_options);
  MarkerPredictor predictor;
  std::vector<Eigen::Vector3d> predicted;
  TrackerOptions tracker_options;
  // The body hides a segment's markers from most cameras for longer than the
  // tracker's default 50 ms; carrying its pose for 0.3 s lets markers that
  // reappear be labelled at once (arm: 93.0 % of frames fully labelled against
  // 87.4 %, still no wrong label; 1 s makes it worse again).
  tracker_options.max_pose_extrapolation_s = 0.3;
  Tracker tracker(marker_template, tracker_options);

  std::ofstream csv((std::filesystem::path(options.out_dir) / "markers.csv").string());
  if (!csv) throw std::runtime_error(options.out_dir + "/markers.csv: cannot write");
  csv << "frame,time_s,label,x_m,y_m,z_m\n" << std::setprecision(9);
  std::vector<std::string> flat_labels;
  for (const auto& segment : marker_template.segments)
    for (const std::string& label : segment.labels) flat_labels.push_back(label);

  for (auto& camera : cameras)
    if (!camera->start(&error)) throw std::runtime_error(error);

  const auto total = static_cast<std::uint64_t>(std::llround(options.seconds * options.fps));
  // The labelled markers as a take (3 rows per trigger, NaN where a label is absent)
  // and the subject's true joints at each trigger: what the joint fit sees and is
  // scored against.
  fitting::MarkerMatrix labelled = fitting::MarkerMatrix::Constant(
      3 * static_cast<Eigen::Index>(total), static_cast<Eigen::Index>(flat_labels.size()),
      std::numeric_limits<double>::quiet_NaN());
  formats::TruthFile joint_truth;
  for (const sim::JointDescription& j : rig->subject().joints())
    joint_truth.joints.push_back(formats::TruthJoint{j.name, j.type == sim::JointType::Hinge ? "hinge" : "ball",
                                                     j.parent, j.child});
  joint_truth.frames.resize(total);
  for (formats::TruthFrame& f : joint_truth.frames) {
    f.joint_centre_in_world.assign(joint_truth.joints.size(), Eigen::Vector3d::Zero());
    f.joint_axis_in_world.assign(joint_truth.joints.size(), Eigen::Vector3d::UnitX());
  }
  const auto frame_wait = options.realtime ? std::chrono::nanoseconds(static_cast<std::int64_t>(3e9 / options.fps))
                                           : std::chrono::nanoseconds(std::chrono::seconds(2));
  std::vector<Head> heads(n);
  std::vector<std::vector<Blob>> blobs(n);
  std::vector<std::vector<Centroid2D>> centroids(n);
  std::vector<Marker3D> markers;
  std::vector<TrackedMarker> tracked;
  std::vector<Eigen::Vector3d> points;
  std::vector<double> residuals;
  std::vector<int> seen_by, track_ids;
  std::vector<char> delivered(n, 0);
  std::vector<double> detect_ms, reconstruct_ms, track_ms, wait_ms;
  ReconstructionScore reconstruction_score;
  LabelScore label_score, live_label_score;
  DemoSummary summary;
  summary.cameras = static_cast<int>(n);
  summary.fps = options.fps;
  std::uint64_t blob_count = 0, camera_frames = 0, marker_count = 0;
  // Frames wait label_window frames before they are scored and written, so that a
  // trajectory labelled late is labelled from its start (within the window), as
  // in a take's post-processing; live_label_score scores the labels as the
  // tracker gave them, frame by frame.
  struct PendingFrame {
    std::uint64_t k = 0;
    double t = 0;
    std::vector<int> truth;  // per input point: the true marker, -1 = ghost
    std::vector<TrackedMarker> markers;
  };
  std::deque<PendingFrame> pending;
  const std::size_t label_window =
      static_cast<std::size_t>(std::max(1.0, std::round(kLabelLookBackS * options.fps)));
  std::vector<int> live_labels;
  // Per input point: its track and the true marker its label names (-1 = none).
  auto scoringLabels = [&](std::span<const TrackedMarker> markers, std::size_t points_count,
                           std::vector<int>* labels, std::vector<int>* tracks) {
    labels->assign(points_count, -1);
    tracks->assign(points_count, -1);
    for (const TrackedMarker& tm : markers) {
      const auto i = static_cast<std::size_t>(tm.input_index);
      (*tracks)[i] = tm.track_id;
      (*labels)[i] = tm.label >= 0 ? label_to_truth[static_cast<std::size_t>(tm.label)] : -1;
    }
  };
  auto finalise = [&](const PendingFrame& f) {
    std::vector<int> labels, tracks;
    scoringLabels(f.markers, f.truth.size(), &labels, &tracks);
    for (const TrackedMarker& tm : f.markers) {
      if (tm.label >= 0 && f.k < total)
        labelled.block<3, 1>(3 * static_cast<Eigen::Index>(f.k), tm.label) = tm.position_in_world;
      csv << f.k << ',' << f.t << ',' << (tm.label >= 0 ? flat_labels[static_cast<std::size_t>(tm.label)] : "")
          << ',' << tm.position_in_world.x() << ',' << tm.position_in_world.y() << ','
          << tm.position_in_world.z() << '\n';
    }
    summary.label_timeline.emplace_back(f.k, label_score.addFrame(f.truth, labels, tracks));
  };
  auto last_progress = Clock::now();

  std::uint64_t next = 0;  // the trigger sequence we expect next
  while (next < total) {
    const auto wait_start = Clock::now();
    for (std::size_t c = 0; c < n; ++c) {
      Head& h = heads[c];
      if (h.buffer) continue;
      const auto deadline = Clock::now() + frame_wait;
      while (!h.buffer) {
        h.buffer = cameras[c]->waitFrame(std::chrono::milliseconds(5));
        if (h.buffer) break;
        // A disconnected or silent camera is left out of this set, not waited for.
        if (!cameras[c]->connected() || Clock::now() >= deadline) break;
      }
    }
    wait_ms.push_back(msSince(wait_start));
    std::uint64_t k = UINT64_MAX;
    for (const Head& h : heads)
      if (h.buffer) k = std::min(k, h.buffer->metadata().trigger_sequence);
    if (k == UINT64_MAX) {
      // No camera delivered: the whole rig is silent for this trigger.
      ++next;
      continue;
    }
    if (k >= total) break;
    next = k + 1;

    const auto detect_start = Clock::now();
    std::size_t in_set = 0;
    for (std::size_t c = 0; c < n; ++c) {
      centroids[c].clear();
      delivered[c] = 0;
      Head& h = heads[c];
      if (!h.buffer || h.buffer->metadata().trigger_sequence != k) continue;
      ++in_set;
      // An incomplete frame is released unread: its camera saw nothing we can use.
      if (h.buffer->metadata().status == drivers::FrameStatus::Success) {
        delivered[c] = 1;
        detectors[c].detect(h.buffer->image(), &blobs[c]);
        removeMaskedBlobs(calibration.masks[c], &blobs[c]);
        for (const Blob& b : blobs[c])
          centroids[c].push_back(Centroid2D{Eigen::Vector2d(b.x, b.y), 2.0 * std::sqrt(b.area_px / M_PI)});
        blob_count += blobs[c].size();
        ++camera_frames;
      }
      cameras[c]->release(h.buffer);
      h.buffer = nullptr;
    }
    if (in_set < n) ++summary.partial_sets;
    detect_ms.push_back(msSince(detect_start));

    const double t = rig->triggerTime(k);
    const auto reconstruct_start = Clock::now();
    predictor.predict(t, &predicted);
    reconstructor.reconstruct(centroids, &markers, nullptr, predicted);
    predictor.update(t, markers);
    reconstruct_ms.push_back(msSince(reconstruct_start));

    points.clear();
    residuals.clear();
    for (const Marker3D& m : markers) {
      points.push_back(m.position_in_world);
      residuals.push_back(m.reprojection_rms_px);
    }
    const auto track_start = Clock::now();
    tracker.update(t, points, &tracked);
    track_ms.push_back(msSince(track_start));
    marker_count += markers.size();

      // Scoring against the truth of this trigger, counting only the cameras that
    // delivered a usable frame of it.
    sim::RigTruth truth = rig->truth(t);
    for (Eigen::Vector3d& x : truth.subject.markers_in_world) x = frame_from_world * x;
    if (k < total) {
      for (std::size_t j = 0; j < truth.subject.joints.size(); ++j) {
        joint_truth.frames[k].joint_centre_in_world[j] = frame_from_world * truth.subject.joints[j].centre_in_world;
        joint_truth.frames[k].joint_axis_in_world[j] = frame_from_world.linear() * truth.subject.joints[j].axis_in_world;
      }
    }
    seen_by.assign(truth.subject.markers_in_world.size(), 0);
    for (std::size_t c = 0; c < n; ++c) {
      if (!delivered[c]) continue;
      for (std::size_t i = 0; i < truth.seen[c].size(); ++i)
        if (truth.resolvable[c][i]) ++seen_by[static_cast<std::size_t>(truth.seen[c][i].marker_index)];
    }
    const std::vector<int> match =
        reconstruction_score.addFrame(truth.subject.markers_in_world, seen_by, points, residuals);
    PendingFrame& frame = pending.emplace_back();
    frame.k = k;
    frame.t = t;
    frame.truth = match;
    frame.markers = tracked;
    scoringLabels(frame.markers, points.size(), &live_labels, &track_ids);
    summary.live_label_timeline.emplace_back(k, live_label_score.addFrame(match, live_labels, track_ids));
    // A trajectory labelled now carries its label back through the frames of the
    // window in which the same track was still unlabelled.
    for (const TrackedMarker& tm : frame.markers) {
      if (tm.label < 0) continue;
      for (auto it = pending.rbegin() + 1; it != pending.rend(); ++it) {
        auto held = std::find_if(it->markers.begin(), it->markers.end(),
                                 [&](const TrackedMarker& o) { return o.track_id == tm.track_id; });
        if (held == it->markers.end()) continue;  // not seen in that frame
        if (held->label >= 0) break;
        held->label = tm.label;
        ++summary.labels_back_filled;
      }
    }
    while (pending.size() > label_window) {
      finalise(pending.front());
      pending.pop_front();
    }
    ++summary.frames;

    if (progress && msSince(last_progress) > 200) {
      last_progress = Clock::now();
      summary.markers_per_frame = double(marker_count) / double(summary.frames);
      summary.ghost_fraction = reconstruction_score.ghostFraction();
      summary.reconstruction_mm = reconstruction_score.error_mm();
      progress(k + 1, total, summary);
    }
  }
  for (const PendingFrame& f : pending) finalise(f);
  pending.clear();
  for (std::size_t c = 0; c < n; ++c) {
    cameras[c]->stop();
    if (heads[c].buffer) cameras[c]->release(heads[c].buffer);
    while (drivers::FrameBuffer* b = cameras[c]->waitFrame(std::chrono::nanoseconds(0))) cameras[c]->release(b);
    const drivers::CameraCounters counters = cameras[c]->counters();
    summary.frames_dropped += counters.dropped;
  }
  csv.close();
  if (!csv) throw std::runtime_error(options.out_dir + "/markers.csv: write failed");

  summary.wall_s = std::chrono::duration<double>(Clock::now() - wall_start).count();
  summary.blobs_per_frame = camera_frames ? double(blob_count) / double(camera_frames) : 0.0;
  summary.markers_per_frame = summary.frames ? double(marker_count) / double(summary.frames) : 0.0;
  summary.reconstruction_mm = reconstruction_score.error_mm();
  summary.reprojection_rms_px = reconstruction_score.reprojectionRmsPx();
  summary.completeness = reconstruction_score.completeness();
  summary.ghost_fraction = reconstruction_score.ghostFraction();
  summary.id_switches = label_score.idSwitches();
  summary.label_accuracy = label_score.frameAccuracy();
  summary.marker_label_accuracy = label_score.markerAccuracy();
  summary.unlabelled_markers = label_score.unlabelledMarkers();
  summary.mislabelled_markers = label_score.mislabelledMarkers();
  summary.labelled_ghosts = label_score.labelledGhosts();
  summary.live_label_accuracy = live_label_score.frameAccuracy();
  summary.live_marker_label_accuracy = live_label_score.markerAccuracy();
  if (!model.joints.empty()) {
    const auto fit_start = Clock::now();
    const fitting::SkeletonModel skeleton = skeletonFromModel(model, flat_labels, model_path, "the labelled markers");
    FitCommandOptions fit_options;  // weighted segments, factorization joints
    const fitting::SkeletonFit fit = fitting::fitSkeleton(labelled, skeleton, skeletonFitOptions(fit_options));
    summary.joints = scoreJoints(fit, skeleton, joint_truth, "the subject's truth");
    for (std::size_t j = 0; j < fit.joints.size(); ++j)
      if (!fit.joints[j].ok()) spdlog::warn("demo: joint '{}' not fitted: {}", fit.joints[j].joint.name, fit.joints[j].error);
    summary.joint_fit_s = std::chrono::duration<double>(Clock::now() - fit_start).count();
  }
  summary.stages = {{"wait for frames (render)", summarise(wait_ms)},
                    {"blob detection", summarise(detect_ms)},
                    {"triangulation", summarise(reconstruct_ms)},
                    {"tracking + labels", summarise(track_ms)}};
  summary.calibration = calibration.figures;
  writeSummaryJson((std::filesystem::path(options.out_dir) / "summary.json").string(), summary);
  return summary;
}

void writeSummaryJson(const std::string& path, const DemoSummary& s) {
  nlohmann::json j;
  j["version"] = 1;
  j["cameras"] = s.cameras;
  j["frames"] = s.frames;
  j["fps"] = s.fps;
  j["wall_s"] = s.wall_s;
  j["frames_dropped"] = s.frames_dropped;
  j["partial_frame_sets"] = s.partial_sets;
  j["blobs_per_frame"] = s.blobs_per_frame;
  j["markers_per_frame"] = s.markers_per_frame;
  j["reconstruction_rms_mm"] = s.reconstruction_mm.rms;
  j["reconstruction_p99_mm"] = s.reconstruction_mm.p99;
  j["reconstruction_max_mm"] = s.reconstruction_mm.max;
  j["reprojection_rms_px"] = s.reprojection_rms_px;
  j["completeness"] = s.completeness;
  j["ghost_fraction"] = s.ghost_fraction;
  j["id_switches"] = s.id_switches;
  j["label_accuracy"] = s.label_accuracy;
  j["marker_label_accuracy"] = s.marker_label_accuracy;
  j["unlabelled_markers"] = s.unlabelled_markers;
  j["mislabelled_markers"] = s.mislabelled_markers;
  j["labelled_ghosts"] = s.labelled_ghosts;
  j["label_look_back_s"] = kLabelLookBackS;
  j["labels_back_filled"] = s.labels_back_filled;
  j["live_label_accuracy"] = s.live_label_accuracy;
  j["live_marker_label_accuracy"] = s.live_marker_label_accuracy;
  j["joints"] = nlohmann::json::array();
  for (const JointError& e : s.joints) {
    nlohmann::json o{{"name", e.name}, {"type", e.type}, {"fitted", e.ok}, {"frames", e.frames}};
    if (e.ok) {
      o["centre_error_mm"] = e.centre_error_mm;
      if (e.type == "hinge") o["axis_error_deg"] = e.axis_error_deg;
    }
    j["joints"].push_back(o);
  }
  j["joint_fit_s"] = s.joint_fit_s;
  if (s.calibration.estimated) {
    const DemoCalibration& c = s.calibration;
    j["calibration"] = {{"reprojection_rms_px", c.reprojection_rms_px},
                        {"wand_length_sd_mm", c.wand_length_sd_mm},
                        {"wand_length_mean_mm", c.wand_length_mean_mm},
                        {"camera_centre_error_mm_max", c.camera_centre_error_mm_max},
                        {"camera_rotation_error_deg_max", c.camera_rotation_error_deg_max},
                        {"floor_tilt_deg", c.floor_tilt_deg},
                        {"floor_origin_error_mm", c.floor_origin_error_mm},
                        {"masked_regions", c.masked_regions},
                        {"wand_frames", c.wand_frames},
                        {"seconds", c.seconds}};
  } else {
    j["calibration"] = {{"true_calibration", true}};
  }
  for (const StageTiming& st : s.stages)
    j["stages_ms"][st.stage] = {{"mean", st.ms.mean}, {"p50", st.ms.p50}, {"p99", st.ms.p99}, {"max", st.ms.max}};
  std::ofstream f(path);
  if (!f) throw std::runtime_error(path + ": cannot write");
  f << j.dump(2) << "\n";
  if (!f) throw std::runtime_error(path + ": write failed");
}

}  // namespace mocap::apps
