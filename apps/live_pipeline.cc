#include "apps/live_pipeline.h"

#include <bit>
#include <cmath>
#include <cstring>
#include <limits>
#include <stdexcept>

#include "apps/fit.h"
#include "apps/subject_model.h"
#include "drivers/frame_buffer.h"

namespace mocap::apps {
namespace {

void mix(std::uint64_t* h, std::uint64_t v) {
  for (int i = 0; i < 8; ++i) {
    *h ^= (v >> (8 * i)) & 0xffu;
    *h *= 0x100000001b3ull;
  }
}
void mixDouble(std::uint64_t* h, double v) { mix(h, std::bit_cast<std::uint64_t>(v)); }

double jsonNumber(const nlohmann::json& j, const char* field, const std::string& where) {
  if (!j.contains(field) || !j[field].is_number())
    throw std::runtime_error(where + ": field '" + field + "': expected a number");
  return j[field].get<double>();
}

}  // namespace

nlohmann::json toJson(const PipelineConfig& c) {
  nlohmann::json j;
  j["frame_rate_hz"] = c.frame_rate_hz;
  j["marker_diameter_m"] = c.marker_diameter_m;
  j["epipolar_tolerance_px"] = c.epipolar_tolerance_px;
  j["two_view_rms_gate"] = c.two_view_rms_gate;
  if (c.volume_in_world) {
    const Eigen::Vector3d lo = c.volume_in_world->min(), hi = c.volume_in_world->max();
    j["volume_min_m"] = {lo.x(), lo.y(), lo.z()};
    j["volume_max_m"] = {hi.x(), hi.y(), hi.z()};
  }
  j["max_pose_extrapolation_s"] = c.max_pose_extrapolation_s;
  j["fit_refresh_every"] = c.fit_refresh_every;
  return j;
}

void fromJson(const nlohmann::json& j, const std::string& where, PipelineConfig* c) {
  if (!j.is_object()) throw std::runtime_error(where + ": expected a JSON object");
  c->frame_rate_hz = jsonNumber(j, "frame_rate_hz", where);
  if (!(c->frame_rate_hz > 0)) throw std::runtime_error(where + ": field 'frame_rate_hz': expected > 0");
  c->marker_diameter_m = jsonNumber(j, "marker_diameter_m", where);
  c->epipolar_tolerance_px = jsonNumber(j, "epipolar_tolerance_px", where);
  c->two_view_rms_gate = jsonNumber(j, "two_view_rms_gate", where);
  c->max_pose_extrapolation_s = jsonNumber(j, "max_pose_extrapolation_s", where);
  const double refresh = jsonNumber(j, "fit_refresh_every", where);
  if (!(refresh >= 1 && refresh <= 1e6 && refresh == std::floor(refresh)))
    throw std::runtime_error(where + ": field 'fit_refresh_every': expected a whole number of frames >= 1");
  c->fit_refresh_every = static_cast<int>(refresh);
  c->volume_in_world.reset();
  if (j.contains("volume_min_m") || j.contains("volume_max_m")) {
    auto vec = [&](const char* field) {
      const nlohmann::json& v = j.at(field);
      if (!v.is_array() || v.size() != 3 || !v[0].is_number() || !v[1].is_number() || !v[2].is_number())
        throw std::runtime_error(where + ": field '" + field + "': expected [x, y, z] in metres");
      return Eigen::Vector3d(v[0].get<double>(), v[1].get<double>(), v[2].get<double>());
    };
    c->volume_in_world = Eigen::AlignedBox3d(vec("volume_min_m"), vec("volume_max_m"));
  }
}

formats::RecordedCentroid recordedCentroid(const Blob& blob) {
  return formats::RecordedCentroid{blob.x, blob.y, static_cast<float>(blob.area_px), static_cast<float>(blob.intensity)};
}

Centroid2D centroidForCore(const formats::RecordedCentroid& c) {
  return Centroid2D{Eigen::Vector2d(c.x_px, c.y_px), 2.0 * std::sqrt(static_cast<double>(c.area_px) / M_PI)};
}

PipelineCore::PipelineCore(PipelineConfig config) : config_(std::move(config)) {
  if (!config_.cameras.empty()) {
    ReconstructionOptions o;
    o.marker_diameter_m = config_.marker_diameter_m;
    o.epipolar_tolerance_px = config_.epipolar_tolerance_px;
    o.two_view_rms_gate = config_.two_view_rms_gate;
    if (config_.volume_in_world) o.volume_in_world = *config_.volume_in_world;
    reconstructor_ = std::make_unique<Reconstructor>(config_.cameras, o);
  }
  MarkerTemplate marker_template;
  if (config_.model) {
    marker_template = templateFromModel(*config_.model, config_.model_path);
    for (const auto& segment : marker_template.segments)
      for (const std::string& label : segment.labels) labels_.push_back(label);
    if (!config_.model->joints.empty()) {
      const fitting::SkeletonModel skeleton =
          skeletonFromModel(*config_.model, labels_, config_.model_path, "the live markers");
      fitting::OnlineFitOptions fit;
      fit.refresh_every = config_.fit_refresh_every;
      fit_ = std::make_unique<fitting::OnlineSkeletonEstimator>(skeleton, static_cast<int>(labels_.size()), fit);
      frame_.resize(3, static_cast<Eigen::Index>(labels_.size()));
    }
  }
  TrackerOptions tracker;
  tracker.max_pose_extrapolation_s = config_.max_pose_extrapolation_s;
  tracker_ = std::make_unique<Tracker>(marker_template, tracker);
}

PipelineCore::~PipelineCore() = default;

void PipelineCore::process(const SetInput& input, std::int64_t* reconstructed_ns, std::int64_t* fitted_ns) {
  const double t = static_cast<double>(input.key) / config_.frame_rate_hz;
  mix(&digest_, input.sequence);
  mix(&digest_, input.key);
  markers_.clear();
  if (reconstructor_) {
    centroids_.resize(input.centroids.size());
    for (std::size_t c = 0; c < input.centroids.size(); ++c) {
      centroids_[c].clear();
      for (const formats::RecordedCentroid& rc : input.centroids[c]) centroids_[c].push_back(centroidForCore(rc));
    }
    predictor_.predict(t, &predicted_);
    reconstructor_->reconstruct(centroids_, &markers_, nullptr, predicted_);
    predictor_.update(t, markers_);
  }
  if (reconstructed_ns) *reconstructed_ns = drivers::hostNowNs();
  points_.clear();
  for (const Marker3D& m : markers_) {
    points_.push_back(m.position_in_world);
    mixDouble(&digest_, m.position_in_world.x());
    mixDouble(&digest_, m.position_in_world.y());
    mixDouble(&digest_, m.position_in_world.z());
  }
  tracker_->update(t, points_, &tracked_);
  if (!have_first_key_) {
    have_first_key_ = true;
    first_key_ = input.key;
  }
  // Keys only increase (the engine emits sets in key order); one row per key since the first.
  const auto row = static_cast<std::uint32_t>(input.key - first_key_);
  rows_ = std::max<std::size_t>(rows_, std::size_t{row} + 1);
  if (!labels_.empty()) row_points_.resize(rows_ * 3 * labels_.size(), std::numeric_limits<float>::quiet_NaN());
  if (fit_) frame_.setConstant(std::numeric_limits<double>::quiet_NaN());
  for (const TrackedMarker& tm : tracked_) {
    mix(&digest_, static_cast<std::uint64_t>(static_cast<std::int64_t>(tm.track_id)));
    mix(&digest_, static_cast<std::uint64_t>(static_cast<std::int64_t>(tm.label)));
    mixDouble(&digest_, tm.position_in_world.x());
    mixDouble(&digest_, tm.position_in_world.y());
    mixDouble(&digest_, tm.position_in_world.z());
    const Eigen::Vector3f mm = (tm.position_in_world * 1000.0).cast<float>();
    if (!labels_.empty()) {
      if (tm.label < 0) continue;
      float* p = &row_points_[(static_cast<std::size_t>(row) * labels_.size() + static_cast<std::size_t>(tm.label)) * 3];
      p[0] = mm.x(), p[1] = mm.y(), p[2] = mm.z();
      if (fit_) frame_.col(tm.label) = tm.position_in_world;
    } else if (tm.track_id >= 0) {
      track_points_.push_back(TrackPoint{row, static_cast<std::uint32_t>(tm.track_id), mm.x(), mm.y(), mm.z()});
      max_track_ = std::max(max_track_, tm.track_id);
    }
  }
  if (fit_) {
    joint_samples_ = fit_->addFrame(frame_);
    for (const fitting::JointSample& j : joint_samples_) {
      mix(&digest_, j.valid ? 1u : 0u);
      if (!j.valid) continue;
      mixDouble(&digest_, j.centre_in_world.x());
      mixDouble(&digest_, j.centre_in_world.y());
      mixDouble(&digest_, j.centre_in_world.z());
    }
  }
  if (fitted_ns) *fitted_ns = drivers::hostNowNs();
  ++processed_;
  marker_count_ += markers_.size();
}

const fitting::OnlineEstimate* PipelineCore::estimate() const { return fit_ ? &fit_->estimate() : nullptr; }

std::vector<JointNow> PipelineCore::joints() const {
  std::vector<JointNow> out;
  if (!fit_ || !config_.model) return out;
  const fitting::OnlineEstimate& e = fit_->estimate();
  for (std::size_t j = 0; j < e.joints.size() && j < config_.model->joints.size(); ++j) {
    JointNow now;
    now.name = config_.model->joints[j].name;
    now.type = config_.model->joints[j].type;
    now.determined = e.joints[j].result.ok();
    now.converged = e.joints[j].converged;
    now.change_mm = e.joints[j].change_m * 1e3;
    const fitting::JointResult& r = e.joints[j].result;
    now.parent = config_.model->joints[j].parent;
    now.centre_in_parent = r.centre_in_parent;
    now.rms_gap_mm = r.rms_gap_m * 1e3;
    now.range_of_motion_deg = r.range_of_motion_deg;
    now.error = r.error;
    if (j < joint_samples_.size() && joint_samples_[j].valid) {
      now.in_world = true;
      now.centre_in_world = joint_samples_[j].centre_in_world;
    }
    out.push_back(now);
  }
  return out;
}

std::vector<JointNow> PipelineCore::finish() {
  if (fit_) fit_->finish();
  return joints();
}

formats::C3dData PipelineCore::c3d() const {
  formats::C3dData d;
  d.point_rate_hz = config_.frame_rate_hz;
  d.point_units = "mm";
  d.frames = static_cast<int>(rows_);
  // C3D's first frame is a 16-bit word: keys beyond it start the file at 1.
  d.first_frame = have_first_key_ && first_key_ < 65535 ? static_cast<int>(first_key_ + 1) : 1;
  std::size_t points = 0;
  if (!labels_.empty()) {
    d.labels = labels_;
    points = labels_.size();
    d.positions = row_points_;
  } else {
    points = static_cast<std::size_t>(max_track_ + 1);
    for (std::size_t i = 0; i < points; ++i) d.labels.push_back("T" + std::to_string(i));
    d.positions.assign(rows_ * points * 3, std::numeric_limits<float>::quiet_NaN());
    for (const TrackPoint& p : track_points_) {
      float* q = &d.positions[(static_cast<std::size_t>(p.row) * points + p.track) * 3];
      q[0] = p.x_mm, q[1] = p.y_mm, q[2] = p.z_mm;
    }
  }
  d.residuals.assign(rows_ * points, -1.0f);
  d.camera_masks.assign(rows_ * points, 0);
  for (std::size_t i = 0; i < rows_ * points; ++i)
    if (!std::isnan(d.positions[3 * i])) d.residuals[i] = 0.0f;
  return d;
}

std::string describe(const JointNow& j) {
  if (!j.determined) return j.name + ": not determined yet (" + (j.error.empty() ? "no frames" : j.error) + ")";
  char text[256];
  std::snprintf(text, sizeof text, "%s: (%.1f, %.1f, %.1f) mm in %s, gap %.2f mm, moved %.3f mm at the last refresh%s",
                j.name.c_str(), 1e3 * j.centre_in_parent.x(), 1e3 * j.centre_in_parent.y(), 1e3 * j.centre_in_parent.z(),
                j.parent.c_str(), j.rms_gap_mm, j.change_mm, j.converged ? " (converged)" : "");
  return text;
}

// ---------------------------------------------------------------------------

LatencyHistogram::LatencyHistogram() : bins_(2000, 0) {}

void LatencyHistogram::add(std::int64_t ns) {
  const double us = std::max(1.0, static_cast<double>(ns) / 1e3);
  const auto bin = static_cast<std::size_t>(std::min(1999.0, std::floor(std::log(us) / std::log(1.01))));
  ++bins_[bin];
  ++count_;
  sum_ns_ += static_cast<double>(std::max<std::int64_t>(0, ns));
  max_ns_ = std::max(max_ns_, ns);
}

double LatencyHistogram::percentileMs(double p) const {
  if (count_ == 0) return 0.0;
  const auto rank = static_cast<std::uint64_t>(std::ceil(p / 100.0 * static_cast<double>(count_)));
  std::uint64_t seen = 0;
  for (std::size_t b = 0; b < bins_.size(); ++b) {
    seen += bins_[b];
    if (seen >= std::max<std::uint64_t>(rank, 1))
      return std::min(std::pow(1.01, static_cast<double>(b + 1)) / 1e3, maxMs());
  }
  return maxMs();
}

nlohmann::json LatencyHistogram::json() const {
  return {{"count", count_}, {"mean_ms", meanMs()}, {"p50_ms", percentileMs(50)}, {"p99_ms", percentileMs(99)},
          {"max_ms", maxMs()}};
}

// ---------------------------------------------------------------------------

LivePipeline::LivePipeline(PipelineConfig config, formats::CentroidRecordingWriter* writer,
                           formats::RawFrameWriter* raw)
    : core_(std::move(config)), writer_(writer), raw_(raw) {}

void LivePipeline::consume(acquisition::FrameSet& set) {
  const std::size_t n = set.frames.size();
  input_.sequence = set.sequence;
  input_.key = set.key;
  input_.camera_mask = set.camera_mask;
  input_.centroids.resize(n);
  members_.resize(0);
  for (std::size_t c = 0; c < n; ++c) {
    const acquisition::SetFrame& f = set.frames[c];
    input_.centroids[c].clear();
    if (!f.buffer) continue;
    formats::CentroidRecord& r = members_.emplace_back();
    r.camera = static_cast<int>(c);
    r.status = static_cast<std::uint8_t>(f.metadata.status);
    r.frame_id = f.metadata.frame_id;
    r.trigger_sequence = f.metadata.trigger_sequence;
    r.device_timestamp_ns = f.metadata.device_timestamp_ns;
    r.host_timestamp_ns = f.metadata.host_timestamp_ns;
    r.flags = (f.flags & acquisition::kFrameImplausibleTimestamp) ? formats::kRecordImplausibleTimestamp : 0;
    r.centroids.clear();
    if (f.detected)
      for (const Blob& b : f.blobs) r.centroids.push_back(recordedCentroid(b));
    input_.centroids[c] = r.centroids;
    if (raw_ && f.metadata.status == drivers::FrameStatus::Success)
      raw_->write(r.camera, r.frame_id, r.trigger_sequence, r.device_timestamp_ns, f.buffer->image());
  }
  core_.process(input_, &set.times.reconstructed_ns, &set.times.fitted_ns);

  formats::FrameSetRecord record;
  record.set_sequence = set.sequence;
  record.key = set.key;
  record.time_ns = set.time_ns;
  record.camera_mask = set.camera_mask;
  record.flags = set.partial ? formats::kSetPartial : 0;
  const acquisition::StageTimes& t = set.times;
  record.stamps = {t.exposure_ns, t.received_ns, t.assembled_ns, t.detected_ns, t.reconstructed_ns, t.fitted_ns};
  std::lock_guard lock(mutex_);
  if (writer_) {
    writer_->writeSet(record, members_);
    writer_->flushIfDue();
  }
  ++sets_;
  partial_ += set.partial;
  markers_per_set_ = core_.markersPerSet();
  received_.add(t.received_ns - t.exposure_ns);
  assembled_.add(t.assembled_ns - t.exposure_ns);
  detected_.add(t.detected_ns - t.exposure_ns);
  reconstructed_.add(t.reconstructed_ns - t.exposure_ns);
  fitted_.add(t.fitted_ns - t.exposure_ns);
  arrival_to_3d_.add(t.reconstructed_ns - t.received_ns);
  // The status line reads joints a few times a second; copying them every set would
  // allocate for nothing.
  if (sets_ - joints_at_ >= 30 || joints_now_.empty()) {
    joints_now_ = core_.joints();
    joints_at_ = sets_;
  }
}

void LivePipeline::dropped(const acquisition::DroppedSets& d) {
  core_.skipped(d.count);
  formats::DroppedSetsRecord r;
  r.first_set_sequence = d.first_sequence;
  r.count = d.count;
  r.reason = static_cast<formats::DropReason>(static_cast<std::uint8_t>(d.reason));
  r.first_key = d.first_key;
  r.last_key = d.last_key;
  r.camera_mask = d.camera_mask;
  std::lock_guard lock(mutex_);
  if (writer_) writer_->writeDropped(r);
  dropped_ += d.count;
}

void LivePipeline::tick() {
  std::lock_guard lock(mutex_);
  if (writer_) writer_->flushIfDue();
}

void LivePipeline::flush() {
  std::lock_guard lock(mutex_);
  if (writer_) writer_->flush();
}

LiveStatus LivePipeline::status() const {
  std::lock_guard lock(mutex_);
  LiveStatus s;
  s.sets = sets_;
  s.dropped_sets = dropped_;
  s.partial_sets = partial_;
  s.markers_per_set = markers_per_set_;
  s.latency_p50_ms = fitted_.percentileMs(50);
  s.latency_p99_ms = fitted_.percentileMs(99);
  s.joints = joints_now_;
  return s;
}

nlohmann::json LivePipeline::latencyReport() const {
  std::lock_guard lock(mutex_);
  return {{"from_exposure",
           {{"received", received_.json()},
            {"assembled", assembled_.json()},
            {"detected_2d", detected_.json()},
            {"reconstructed_3d", reconstructed_.json()},
            {"fitted", fitted_.json()}}},
          {"arrival_to_3d", arrival_to_3d_.json()}};
}

}  // namespace mocap::apps
