// The live pipeline: what happens to each frame set after blob detection —
// triangulation, tracking (labels from the subject's model), the on-line joint
// estimator — and the take it records. The same PipelineCore runs in `mocap replay`,
// fed from the recorded centroids, so a replay gives the live run's results bit for
// bit: the live run records each frame's centroids exactly as the core sees them
// (converted once to the recorded form, f64 positions and f32 areas) and the core
// takes its time from the set's key, never from a clock.
#pragma once

#include <cstdint>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "acquisition/frame_set.h"
#include "fitting/online_fit.h"
#include "formats/c3d.h"
#include "formats/centroid_recording.h"
#include "formats/model_file.h"
#include "formats/raw_frames.h"
#include "triangulation/camera_model.h"
#include "triangulation/marker_predictor.h"
#include "triangulation/reconstruction.h"
#include "triangulation/tracker.h"

namespace mocap::apps {

// Everything the core's results depend on besides the centroids; stored in the take
// (pipeline.json) so that replay rebuilds the same core.
struct PipelineConfig {
  double frame_rate_hz = 120.0;          // set time = key / rate
  std::vector<CameraModel> cameras;      // empty: uncalibrated, 2D only
  double marker_diameter_m = 0.014;
  double epipolar_tolerance_px = 0.35;
  double two_view_rms_gate = 6.0;
  std::optional<Eigen::AlignedBox3d> volume_in_world;
  double max_pose_extrapolation_s = 0.3;
  std::optional<formats::SubjectModel> model;  // labels and joints; none: unlabelled tracks
  std::string model_path;                      // for messages
  int fit_refresh_every = 120;
};

nlohmann::json toJson(const PipelineConfig& config);  // cameras and model not included
// Reads what toJson wrote into *config (cameras and model untouched); throws
// std::runtime_error naming `where` and the field.
void fromJson(const nlohmann::json& j, const std::string& where, PipelineConfig* config);

// A frame set as the core sees it.
struct SetInput {
  std::uint64_t sequence = 0;
  std::uint64_t key = 0;
  std::uint64_t camera_mask = 0;
  // Per camera: its centroids (empty when missing or when its frame was not good).
  std::vector<std::vector<formats::RecordedCentroid>> centroids;
};

struct JointNow {
  std::string name;
  std::string type;  // ball | hinge
  bool determined = false;
  bool converged = false;
  double change_mm = 0;  // since the last refresh
  std::string parent;    // segment the centre is expressed in
  Eigen::Vector3d centre_in_parent = Eigen::Vector3d::Zero();
  double rms_gap_mm = 0;
  double range_of_motion_deg = 0;
  std::string error;     // why it is not determined yet
  bool in_world = false;  // centre_in_world is this set's (both segments seen)
  Eigen::Vector3d centre_in_world = Eigen::Vector3d::Zero();
};
std::string describe(const JointNow& joint);  // one line, for status lines and summaries

class PipelineCore {
 public:
  explicit PipelineCore(PipelineConfig config);
  ~PipelineCore();

  // One set, in sequence order. *reconstructed_ns / *fitted_ns (when given) get the
  // host time after 3D and after tracking and fitting.
  void process(const SetInput& input, std::int64_t* reconstructed_ns = nullptr, std::int64_t* fitted_ns = nullptr);
  void skipped(std::uint64_t count) { skipped_ += count; }  // dropped sets (not processed)

  bool calibrated() const { return reconstructor_ != nullptr; }
  const PipelineConfig& config() const { return config_; }
  const std::vector<Marker3D>& markers() const { return markers_; }
  const std::vector<TrackedMarker>& tracked() const { return tracked_; }
  std::vector<JointNow> joints() const;
  const fitting::OnlineEstimate* estimate() const;  // null without a model with joints
  std::uint64_t processed() const { return processed_; }
  double markersPerSet() const { return processed_ ? double(marker_count_) / double(processed_) : 0.0; }
  // FNV-1a 64 over every result bit: sequence, key, markers, tracks, labels, joints.
  std::uint64_t digest() const { return digest_; }
  // The 3D markers as C3D: one point per label with a model, else one per track.
  formats::C3dData c3d() const;
  // Finishes the on-line fit (final solve) and returns the joints.
  std::vector<JointNow> finish();

 private:
  PipelineConfig config_;
  std::unique_ptr<Reconstructor> reconstructor_;
  MarkerPredictor predictor_;
  std::unique_ptr<Tracker> tracker_;
  std::unique_ptr<fitting::OnlineSkeletonEstimator> fit_;
  std::vector<std::string> labels_;
  std::vector<std::vector<Centroid2D>> centroids_;
  std::vector<Eigen::Vector3d> predicted_, points_;
  std::vector<Marker3D> markers_;
  std::vector<TrackedMarker> tracked_;
  std::vector<fitting::JointSample> joint_samples_;
  Eigen::Matrix3Xd frame_;
  std::uint64_t processed_ = 0, skipped_ = 0, marker_count_ = 0;
  std::uint64_t digest_ = 0xcbf29ce484222325ull;
  // C3D rows: one per key from the first set's (a dropped or missing set is a row of
  // gaps, so the timeline stays the rig's).
  bool have_first_key_ = false;
  std::uint64_t first_key_ = 0;
  std::size_t rows_ = 0;
  std::vector<float> row_points_;  // with a model: rows x labels x 3, mm (NaN gaps)
  struct TrackPoint {
    std::uint32_t row = 0, track = 0;
    float x_mm = 0, y_mm = 0, z_mm = 0;
  };
  std::vector<TrackPoint> track_points_;  // without a model
  int max_track_ = -1;
};

// Converts a blob to the recorded form the core reads (once, in one place).
formats::RecordedCentroid recordedCentroid(const Blob& blob);
Centroid2D centroidForCore(const formats::RecordedCentroid& c);

// Latency in a fixed number of logarithmic bins (1 % wide from 1 us to 100 s): the
// percentiles of a capture of any length in constant memory.
class LatencyHistogram {
 public:
  LatencyHistogram();
  void add(std::int64_t ns);
  std::uint64_t count() const { return count_; }
  double percentileMs(double p) const;  // upper edge of the bin holding the p-th sample
  double maxMs() const { return max_ns_ / 1e6; }
  double meanMs() const { return count_ ? sum_ns_ / double(count_) / 1e6 : 0.0; }
  nlohmann::json json() const;  // {count, mean_ms, p50_ms, p99_ms, max_ms}

 private:
  std::vector<std::uint64_t> bins_;
  std::uint64_t count_ = 0;
  double sum_ns_ = 0;
  std::int64_t max_ns_ = 0;
};

struct LiveStatus {
  std::uint64_t sets = 0, dropped_sets = 0, partial_sets = 0;
  double markers_per_set = 0;
  std::size_t markers_now = 0;
  double latency_p50_ms = 0, latency_p99_ms = 0;  // exposure to fitted
  std::vector<JointNow> joints;
};

// The engine's consumer: records every set (and every dropped run) into the take and
// runs the core on it. Writes happen on the engine's pipeline thread; tick() (any
// other thread) flushes a chunk that has waited its time when no set comes.
class LivePipeline : public acquisition::FrameSetConsumer {
 public:
  // writer may be null (nothing recorded); raw (optional) gets every good frame's pixels.
  LivePipeline(PipelineConfig config, formats::CentroidRecordingWriter* writer, formats::RawFrameWriter* raw = nullptr);
  void consume(acquisition::FrameSet& set) override;
  void dropped(const acquisition::DroppedSets& dropped) override;
  void tick();
  void flush();  // writes the chunk being filled now (the end of the capture)
  LiveStatus status() const;
  // After the engine stopped.
  PipelineCore& core() { return core_; }
  nlohmann::json latencyReport() const;  // per stage, from exposure; and arrival -> 3D

 private:
  PipelineCore core_;
  formats::CentroidRecordingWriter* writer_;
  formats::RawFrameWriter* raw_;
  mutable std::mutex mutex_;  // writer_ (tick vs. the pipeline thread) and the status
  SetInput input_;
  std::vector<formats::CentroidRecord> members_;
  LatencyHistogram received_, assembled_, detected_, reconstructed_, fitted_, arrival_to_3d_;
  std::uint64_t sets_ = 0, dropped_ = 0, partial_ = 0;
  std::vector<JointNow> joints_now_;
  std::uint64_t joints_at_ = 0;
  double markers_per_set_ = 0;  // the core's, copied under the lock for status()
};

}  // namespace mocap::apps
