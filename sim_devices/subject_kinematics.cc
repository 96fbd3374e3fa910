// The kinematic chain shared by all scenarios: forward kinematics, marker layouts,
// soft-tissue artefact, noise, and the Subject that puts them together.
#include "sim_devices/subject_kinematics.h"

#include <Eigen/SVD>
#include <algorithm>
#include <cmath>
#include <stdexcept>

namespace mocap::sim::detail {

Eigen::Matrix3d jointRotation(const JointModel& joint, const Eigen::Vector3d& q) {
  switch (joint.param) {
    case JointParam::Hinge:
      return Eigen::AngleAxisd(q[0], joint.axis_in_child).matrix();
    case JointParam::CardanXYZ:
      return rotX(q[0]) * rotY(q[1]) * rotZ(q[2]);
    case JointParam::GlobeZXZ:
      return rotZ(q[0]) * rotX(q[1]) * rotZ(q[2]);
  }
  throw std::logic_error("jointRotation: unknown parametrisation");
}

std::vector<Eigen::Isometry3d> forwardKinematics(const BodyModel& body, const Posture& posture) {
  if (posture.angles.size() != body.joints.size())
    throw std::logic_error("forwardKinematics: posture has " +
                           std::to_string(posture.angles.size()) + " joint angle sets for " +
                           std::to_string(body.joints.size()) + " joints");
  std::vector<Eigen::Isometry3d> world_from_segment(body.segments.size(),
                                                    Eigen::Isometry3d::Identity());
  world_from_segment[0] = posture.world_from_root;
  for (std::size_t j = 0; j < body.joints.size(); ++j) {
    const JointModel& joint = body.joints[j];
    // The child's origin is the joint centre, hence fixed in both frames by construction.
    Eigen::Isometry3d parent_from_child = Eigen::Isometry3d::Identity();
    parent_from_child.translation() = joint.centre_in_parent;
    parent_from_child.linear() =
        joint.parent_from_child_neutral * jointRotation(joint, posture.angles[j]);
    world_from_segment[joint.child] = world_from_segment[joint.parent] * parent_from_child;
  }
  return world_from_segment;
}

double skinOffset(const SubjectOptions& options) { return 0.5 * options.marker_diameter_m + 0.002; }

std::vector<double> windowSamples(double duration_s) {
  const int n = std::clamp(static_cast<int>(std::ceil(duration_s * 200.0)), 1000, 20000);
  std::vector<double> t(n);
  for (int i = 0; i < n; ++i) t[i] = duration_s * (i + 0.5) / n;
  return t;
}

namespace {

constexpr double kMinSpacing = 0.040;       // marker centres within a segment
constexpr double kMinDenseSpacing = 0.030;  // the floor for dense layouts
constexpr double kMinDistanceGap = 0.015;  // sparse layouts: between sorted pair distances
constexpr double kMinSignatureGap = 0.005; // dense layouts: between distance signatures
constexpr double kMinPlaneRms = 0.004;     // RMS distance from the best plane (chirality)
constexpr double kLayoutClearance = 0.005; // from other body parts at every probe posture

struct SkinFrame {
  Eigen::Vector3d a, u, v, w;
  double radius;
  Eigen::Vector3d at(double s, double psi) const {
    return a + s * u + radius * (std::cos(psi) * v + std::sin(psi) * w);
  }
};

SkinFrame skinFrame(const SegmentModel& segment, double offset) {
  SkinFrame f;
  f.a = segment.capsule_a_in_segment;
  f.u = (segment.capsule_b_in_segment - segment.capsule_a_in_segment).normalized();
  f.v = (segment.skin.reference_dir - segment.skin.reference_dir.dot(f.u) * f.u).normalized();
  f.w = f.u.cross(f.v);
  f.radius = segment.description.capsule_radius_m + offset;
  return f;
}

double planeRms(const std::vector<Eigen::Vector3d>& p) {
  Eigen::Matrix3Xd m(3, p.size());
  for (std::size_t i = 0; i < p.size(); ++i) m.col(i) = p[i];
  m.colwise() -= m.rowwise().mean();
  const Eigen::JacobiSVD<Eigen::Matrix3Xd> svd(m);
  return svd.singularValues()[2] / std::sqrt(static_cast<double>(p.size()));
}

bool distancesSeparated(const std::vector<Eigen::Vector3d>& p) {
  std::vector<double> d;
  for (std::size_t i = 0; i < p.size(); ++i)
    for (std::size_t j = i + 1; j < p.size(); ++j) d.push_back((p[i] - p[j]).norm());
  std::sort(d.begin(), d.end());
  if (d.front() < kMinSpacing) return false;
  for (std::size_t i = 1; i < d.size(); ++i)
    if (d[i] - d[i - 1] < kMinDistanceGap) return false;
  return true;
}

bool signaturesSeparated(const std::vector<Eigen::Vector3d>& p) {
  std::vector<std::vector<double>> sig(p.size());
  for (std::size_t i = 0; i < p.size(); ++i) {
    for (std::size_t j = 0; j < p.size(); ++j)
      if (j != i) sig[i].push_back((p[i] - p[j]).norm());
    std::sort(sig[i].begin(), sig[i].end());
  }
  for (std::size_t i = 0; i < p.size(); ++i)
    for (std::size_t j = i + 1; j < p.size(); ++j) {
      double gap = 0.0;
      for (std::size_t k = 0; k < sig[i].size(); ++k)
        gap = std::max(gap, std::abs(sig[i][k] - sig[j][k]));
      if (gap < kMinSignatureGap) return false;
    }
  return true;
}

double distanceToSegment(const Eigen::Vector3d& p, const Eigen::Vector3d& a,
                         const Eigen::Vector3d& b) {
  const Eigen::Vector3d d = b - a;
  const double s = std::clamp((p - a).dot(d) / d.squaredNorm(), 0.0, 1.0);
  return (p - a - s * d).norm();
}

// The other segments' capsules, in one segment's frame, at every probe posture: a
// skin site is usable when no posture buries it in another body part.
class Clearance {
 public:
  Clearance(const BodyModel& body, std::size_t segment, double skin_radius,
            const std::vector<std::vector<Eigen::Isometry3d>>& world_from_segment) {
    const SegmentModel& own = body.segments[segment];
    const Eigen::Vector3d own_mid = 0.5 * (own.capsule_a_in_segment + own.capsule_b_in_segment);
    const double own_half = 0.5 * (own.capsule_b_in_segment - own.capsule_a_in_segment).norm();
    for (const auto& poses : world_from_segment) {
      const Eigen::Isometry3d own_from_world = poses[segment].inverse();
      for (std::size_t c = 0; c < body.segments.size(); ++c) {
        const SegmentModel& other = body.segments[c];
        if (c == segment || !other.has_capsule) continue;
        const Eigen::Isometry3d own_from_other = own_from_world * poses[c];
        const Capsule capsule{own_from_other * other.capsule_a_in_segment,
                              own_from_other * other.capsule_b_in_segment,
                              other.description.capsule_radius_m + kLayoutClearance};
        // Midpoint distance less both half lengths bounds the axis-to-axis distance
        // from below; skip capsules that cannot reach the skin.
        const double bound =
            (0.5 * (capsule.a_in_world + capsule.b_in_world) - own_mid).norm() - own_half -
            0.5 * (capsule.b_in_world - capsule.a_in_world).norm();
        if (bound - skin_radius >= capsule.radius_m) continue;
        capsules_.push_back(capsule);
      }
    }
  }
  bool clear(const Eigen::Vector3d& p_in_segment) const {
    for (const Capsule& c : capsules_)
      if (distanceToSegment(p_in_segment, c.a_in_world, c.b_in_world) < c.radius_m) return false;
    return true;
  }

 private:
  std::vector<Capsule> capsules_;  // "world" here means the segment's own frame
};

std::vector<Eigen::Vector3d> generateLayout(const SegmentModel& segment, int count,
                                            double offset, const Clearance& clearance) {
  const SkinFrame frame = skinFrame(segment, offset);
  const SkinRegion& r = segment.skin;
  DrawSequence draws(hashString(segment.description.name), static_cast<std::uint64_t>(count));
  auto candidate = [&] {
    for (int tries = 0; tries < 10000; ++tries) {
      const Eigen::Vector3d p = frame.at(draws.uniform(r.axial_lo_m, r.axial_hi_m),
                                         draws.uniform(r.angle_lo_rad, r.angle_hi_rad));
      if (clearance.clear(p)) return p;
    }
    throw std::logic_error("addMarkerLayouts: the skin region of '" + segment.description.name +
                           "' is buried by other body parts");
  };
  if (count <= 6) {
    // Random subsets of a growing pool of usable sites: the clearance test is the
    // expensive part, so each site is tested once.
    std::vector<Eigen::Vector3d> pool;
    for (int attempt = 0; attempt < 200000; ++attempt) {
      if (attempt % 20000 == 0)
        for (int i = 0; i < 32; ++i) pool.push_back(candidate());
      std::vector<std::size_t> pick;
      while (static_cast<int>(pick.size()) < count) {
        const auto k = std::min(pool.size() - 1,
                                static_cast<std::size_t>(draws.uniform() * pool.size()));
        if (std::find(pick.begin(), pick.end(), k) == pick.end()) pick.push_back(k);
      }
      std::vector<Eigen::Vector3d> p;
      for (std::size_t k : pick) p.push_back(pool[k]);
      if (distancesSeparated(p) && planeRms(p) >= kMinPlaneRms) return p;
    }
  } else {
    // Greedy dart throwing at the widest spacing the region can hold: a foot has no
    // room for 15 markers 40 mm apart (nor has a real one).
    for (double spacing : {kMinSpacing, 0.035, kMinDenseSpacing}) {
      for (int attempt = 0; attempt < 100; ++attempt) {
        std::vector<Eigen::Vector3d> p;
        for (int tries = 0; tries < 300 * count && static_cast<int>(p.size()) < count; ++tries) {
          const Eigen::Vector3d c = candidate();
          bool ok = true;
          for (const auto& q : p) ok = ok && (c - q).norm() >= spacing;
          if (ok) p.push_back(c);
        }
        if (static_cast<int>(p.size()) == count && signaturesSeparated(p) &&
            planeRms(p) >= kMinPlaneRms)
          return p;
      }
    }
  }
  throw std::logic_error("addMarkerLayouts: segment '" + segment.description.name +
                         "' cannot hold " + std::to_string(count) + " markers");
}

// Soft-tissue artefact of one marker, see subject.h.
struct StaTerm {
  int joint = 0, component = 0;
  Eigen::Vector3d linear = Eigen::Vector3d::Zero(), quadratic = Eigen::Vector3d::Zero();
};

struct MarkerSta {
  std::vector<StaTerm> terms;
  Eigen::Vector3d sine = Eigen::Vector3d::Zero();
  double frequency_hz = 0, phase = 0;
  double sine_mean = 0;  // over the window, removed so that the artefact has zero mean
};

class KinematicSubject final : public Subject {
 public:
  KinematicSubject(BodyModel body, std::unique_ptr<Motion> motion,
                   const SubjectOptions& options, std::vector<SegmentDescription> segments,
                   std::vector<JointDescription> joints, std::vector<MarkerDescription> markers)
      : Subject(std::move(segments), std::move(joints), std::move(markers)),
        body_(std::move(body)),
        motion_(std::move(motion)),
        options_(options) {
    if (body_.soft_tissue && options_.sta_rms_m > 0.0) buildSoftTissue();
  }

  std::string name() const override { return body_.name; }

  SubjectFrame sample(double time_s) const override {
    const Posture posture = motion_->at(time_s);
    const std::vector<Eigen::Isometry3d> world_from_segment = forwardKinematics(body_, posture);
    SubjectFrame frame;
    frame.time_s = time_s;
    frame.bones.reserve(body_.segments.size());
    for (std::size_t s = 0; s < body_.segments.size(); ++s) {
      frame.bones.push_back({body_.segments[s].description.name, world_from_segment[s]});
      const SegmentModel& seg = body_.segments[s];
      if (seg.has_capsule)
        frame.occluders.push_back({world_from_segment[s] * seg.capsule_a_in_segment,
                                   world_from_segment[s] * seg.capsule_b_in_segment,
                                   seg.description.capsule_radius_m});
    }
    frame.joints.reserve(body_.joints.size());
    for (std::size_t j = 0; j < body_.joints.size(); ++j) {
      const JointModel& joint = body_.joints[j];
      const JointDescription& desc = joints()[j];
      const Eigen::Isometry3d& world_from_parent = world_from_segment[joint.parent];
      JointState state;
      state.name = joint.name;
      state.type = desc.type;
      state.centre_in_world = world_from_parent * joint.centre_in_parent;
      if (desc.type == JointType::Hinge)
        state.axis_in_world = world_from_parent.linear() * desc.axis_in_parent;
      frame.joints.push_back(state);
    }
    // Time quantised to 1 us keys the noise: two requests for the same frame time agree
    // even if the caller computed the time slightly differently.
    const auto time_key = static_cast<std::uint64_t>(std::llround(time_s * 1e6));
    frame.markers_in_world.reserve(body_.markers.size());
    for (std::size_t m = 0; m < body_.markers.size(); ++m) {
      const MarkerModel& marker = body_.markers[m];
      Eigen::Vector3d in_segment = marker.description.position_in_segment;
      if (!sta_.empty()) in_segment += softTissue(m, posture, time_s);
      Eigen::Vector3d in_world = world_from_segment[marker.segment] * in_segment;
      if (options_.noise_m > 0.0) {
        for (int k = 0; k < 3; ++k) {
          const std::uint64_t h1 = hashKey(options_.seed, 0x4e000000ULL + m, time_key, 2 * k);
          const std::uint64_t h2 = hashKey(options_.seed, 0x4e000000ULL + m, time_key, 2 * k + 1);
          in_world[k] += options_.noise_m * gaussianFromHash(h1, h2);
        }
      }
      frame.markers_in_world.push_back(in_world);
    }
    return frame;
  }

 private:
  Eigen::Vector3d softTissue(std::size_t m, const Posture& posture, double t) const {
    return softTissueOf(sta_[m], posture, t);
  }

  static std::size_t angleKey(int joint, int component) {
    return static_cast<std::size_t>(3 * joint + component);
  }

  void buildSoftTissue() {
    const std::vector<double> times = windowSamples(options_.duration_hint_s);
    std::vector<Posture> postures;
    postures.reserve(times.size());
    for (double t : times) postures.push_back(motion_->at(t));

    // Window means of each angle and of its squared deviation centre the terms.
    mean_angle_.assign(3 * body_.joints.size(), 0.0);
    mean_sq_dev_.assign(3 * body_.joints.size(), 0.0);
    for (const Posture& p : postures)
      for (std::size_t j = 0; j < body_.joints.size(); ++j)
        for (int c = 0; c < 3; ++c) mean_angle_[angleKey(j, c)] += p.angles[j][c];
    for (double& v : mean_angle_) v /= static_cast<double>(postures.size());
    for (const Posture& p : postures)
      for (std::size_t j = 0; j < body_.joints.size(); ++j)
        for (int c = 0; c < 3; ++c) {
          const double dq = p.angles[j][c] - mean_angle_[angleKey(j, c)];
          mean_sq_dev_[angleKey(j, c)] += dq * dq;
        }
    for (double& v : mean_sq_dev_) v /= static_cast<double>(postures.size());

    sta_.resize(body_.markers.size());
    for (std::size_t m = 0; m < body_.markers.size(); ++m) {
      const MarkerModel& marker = body_.markers[m];
      const SegmentModel& seg = body_.segments[marker.segment];
      DrawSequence draws(options_.seed, 0x57a00000ULL + m);
      // Skin slides along the surface more than it moves radially.
      Eigen::Vector3d radial = Eigen::Vector3d::Zero();
      if (seg.has_capsule) {
        const Eigen::Vector3d u =
            (seg.capsule_b_in_segment - seg.capsule_a_in_segment).normalized();
        const Eigen::Vector3d r = marker.description.position_in_segment - seg.capsule_a_in_segment;
        radial = (r - r.dot(u) * u).normalized();
      }
      auto tangential = [&](Eigen::Vector3d v) { return v - 0.7 * v.dot(radial) * radial; };

      MarkerSta& sta = sta_[m];
      for (std::size_t j = 0; j < body_.joints.size(); ++j) {
        const JointModel& joint = body_.joints[j];
        const bool adjacent = joint.parent == marker.segment || joint.child == marker.segment;
        // Root segments (no parent joint) keep the sinusoid only.
        if (!adjacent || seg.parent < 0) continue;
        for (int c = 0; c < joint.angle_count(); ++c) {
          StaTerm term;
          term.joint = static_cast<int>(j);
          term.component = c;
          term.linear = tangential(draws.gaussianVector());
          term.quadratic = 0.5 * tangential(draws.gaussianVector());
          sta.terms.push_back(term);
        }
      }
      sta.frequency_hz = draws.uniform(0.2, 0.8);
      sta.phase = draws.uniform(0.0, kTwoPi);
      const Eigen::Vector3d sine_dir = tangential(draws.gaussianVector()).normalized();
      for (double t : times) sta.sine_mean += std::sin(kTwoPi * sta.frequency_hz * t + sta.phase);
      sta.sine_mean /= static_cast<double>(times.size());

      // Joint part to unit RMS, then a sinusoid of RMS 0.35 (root segments: 1), then
      // the whole to sta_rms_m, all over the same window.
      auto rms = [&](const MarkerSta& s) {
        double sum = 0.0;
        for (std::size_t i = 0; i < times.size(); ++i)
          sum += softTissueOf(s, postures[i], times[i]).squaredNorm();
        return std::sqrt(sum / static_cast<double>(times.size()));
      };
      if (!sta.terms.empty()) {
        const double joint_rms = rms(sta);
        if (joint_rms > 1e-12)
          for (StaTerm& term : sta.terms) {
            term.linear /= joint_rms;
            term.quadratic /= joint_rms;
          }
        else
          sta.terms.clear();  // no motion of the adjacent joints in the window
      }
      sta.sine = sine_dir * (sta.terms.empty() ? 1.0 : 0.35) * std::sqrt(2.0);
      const double total = rms(sta);
      const double scale = total > 1e-12 ? options_.sta_rms_m / total : 0.0;
      sta.sine *= scale;
      for (StaTerm& term : sta.terms) {
        term.linear *= scale;
        term.quadratic *= scale;
      }
    }
  }

  Eigen::Vector3d softTissueOf(const MarkerSta& sta, const Posture& posture, double t) const {
    Eigen::Vector3d d =
        sta.sine * (std::sin(kTwoPi * sta.frequency_hz * t + sta.phase) - sta.sine_mean);
    for (const StaTerm& term : sta.terms) {
      const std::size_t key = angleKey(term.joint, term.component);
      const double dq = posture.angles[term.joint][term.component] - mean_angle_[key];
      d += term.linear * dq + term.quadratic * (dq * dq - mean_sq_dev_[key]);
    }
    return d;
  }

  BodyModel body_;
  std::unique_ptr<Motion> motion_;
  SubjectOptions options_;
  std::vector<MarkerSta> sta_;         // empty: no soft tissue
  std::vector<double> mean_angle_;     // per (joint, component), over the window
  std::vector<double> mean_sq_dev_;
};

}  // namespace

void addMarkerLayouts(BodyModel& body, int count, const SubjectOptions& options,
                      const std::vector<Posture>& probe_postures) {
  const double offset = skinOffset(options);
  std::vector<std::vector<Eigen::Isometry3d>> poses;
  poses.reserve(probe_postures.size());
  for (const Posture& p : probe_postures) poses.push_back(forwardKinematics(body, p));
  for (std::size_t s = 0; s < body.segments.size(); ++s) {
    const SegmentModel& seg = body.segments[s];
    if (!seg.has_capsule) continue;
    const std::vector<Eigen::Vector3d> layout =
        generateLayout(
        seg, count, offset,
        Clearance(body, s, seg.description.capsule_radius_m + offset, poses));
    for (int i = 0; i < count; ++i) {
      MarkerModel marker;
      marker.description.label = seg.label_prefix + std::to_string(i + 1);
      marker.description.segment = seg.description.name;
      marker.description.position_in_segment = layout[i];
      marker.segment = static_cast<int>(s);
      body.markers.push_back(marker);
    }
  }
}

std::unique_ptr<Subject> makeKinematicSubject(BodyModel body, std::unique_ptr<Motion> motion,
                                              const SubjectOptions& options) {
  validateOrThrow(options);
  if (body.segments.empty() || body.segments[0].parent != -1)
    throw std::logic_error("makeKinematicSubject: the first segment must be the root");
  std::vector<SegmentDescription> segments;
  for (std::size_t s = 0; s < body.segments.size(); ++s) {
    SegmentModel& seg = body.segments[s];
    if (s > 0 && (seg.parent < 0 || seg.parent >= static_cast<int>(s)))
      throw std::logic_error("makeKinematicSubject: parents must precede children");
    seg.description.parent = seg.parent < 0 ? "" : body.segments[seg.parent].description.name;
    segments.push_back(seg.description);
  }
  std::vector<JointDescription> joints;
  for (JointModel& joint : body.joints) {
    joint.axis_in_child.normalize();
    JointDescription d;
    d.name = joint.name;
    d.type = joint.param == JointParam::Hinge ? JointType::Hinge : JointType::Ball;
    d.parent = body.segments[joint.parent].description.name;
    d.child = body.segments[joint.child].description.name;
    d.centre_in_parent = joint.centre_in_parent;
    if (d.type == JointType::Hinge) {
      d.axis_in_child = joint.axis_in_child;
      d.axis_in_parent = joint.parent_from_child_neutral * d.axis_in_child;
    }
    joints.push_back(d);
  }
  std::vector<MarkerDescription> markers;
  for (const MarkerModel& m : body.markers) markers.push_back(m.description);
  return std::make_unique<KinematicSubject>(std::move(body), std::move(motion), options,
                                            std::move(segments), std::move(joints),
                                            std::move(markers));
}

}  // namespace mocap::sim::detail
