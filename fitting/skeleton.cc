#include "fitting/skeleton.h"

#include <Eigen/Cholesky>
#include <Eigen/LU>
#include <limits>
#include <set>
#include <utility>
#include <stdexcept>

namespace mocap::fitting {

int SkeletonModel::segmentIndex(const std::string& name) const {
  for (std::size_t i = 0; i < segments.size(); ++i)
    if (segments[i].name == name) return static_cast<int>(i);
  return -1;
}

bool SkeletonModel::IsValid(int marker_columns, std::string* error) const {
  const auto fail = [&](const std::string& what) {
    if (error) *error = what;
    return false;
  };
  if (segments.empty()) return fail("the model has no segments");
  std::set<std::string> names;
  std::vector<int> owner(marker_columns > 0 ? marker_columns : 0, -1);
  for (std::size_t s = 0; s < segments.size(); ++s) {
    const SkeletonSegment& seg = segments[s];
    if (seg.name.empty()) return fail("segment " + std::to_string(s) + " has no name");
    if (!names.insert(seg.name).second) return fail("segment '" + seg.name + "' is defined twice");
    if (seg.columns.size() < 3)
      return fail("segment '" + seg.name + "' has " + std::to_string(seg.columns.size()) +
                  " markers; a rigid segment needs at least 3");
    for (int c : seg.columns) {
      if (c < 0 || c >= marker_columns)
        return fail("segment '" + seg.name + "': marker column " + std::to_string(c) + " is out of range");
      if (owner[c] >= 0)
        return fail("segment '" + seg.name + "': marker column " + std::to_string(c) + " also belongs to segment '" +
                    segments[owner[c]].name + "'");
      owner[c] = static_cast<int>(s);
    }
    if (seg.rest_positions_in_segment.cols() != 0 &&
        seg.rest_positions_in_segment.cols() != static_cast<Eigen::Index>(seg.columns.size()))
      return fail("segment '" + seg.name + "': " + std::to_string(seg.rest_positions_in_segment.cols()) +
                  " rest positions for " + std::to_string(seg.columns.size()) + " markers");
  }
  std::vector<int> parent_of(segments.size(), -1);
  std::set<std::string> joint_names;
  for (const SkeletonJoint& j : joints) {
    if (j.name.empty()) return fail("a joint has no name");
    if (!joint_names.insert(j.name).second) return fail("joint '" + j.name + "' is defined twice");
    const int p = segmentIndex(j.parent), c = segmentIndex(j.child);
    if (p < 0) return fail("joint '" + j.name + "': no segment named '" + j.parent + "' (parent)");
    if (c < 0) return fail("joint '" + j.name + "': no segment named '" + j.child + "' (child)");
    if (p == c) return fail("joint '" + j.name + "' joins segment '" + j.parent + "' to itself");
    if (parent_of[c] >= 0)
      return fail("joint '" + j.name + "': segment '" + j.child + "' already has a parent ('" +
                  segments[parent_of[c]].name + "'); the joints must form a tree");
    parent_of[c] = p;
  }
  // A cycle: following parents from some segment comes back to it.
  for (std::size_t s = 0; s < segments.size(); ++s) {
    int at = static_cast<int>(s);
    for (std::size_t steps = 0; at >= 0; ++steps) {
      at = parent_of[at];
      if (at == static_cast<int>(s) || steps > segments.size())
        return fail("the joints form a cycle through segment '" + segments[s].name + "'");
    }
  }
  return true;
}

bool SkeletonFitOptions::IsValid(std::string* error) const {
  if (!rigid.IsValid(error)) return false;
  if (segments == SegmentModel::Quadratic && !quadratic.IsValid(error)) return false;
  if (!joint.IsValid(error)) return false;
  if (!diagnosis.IsValid(error)) return false;
  if (!refinement.IsValid(error)) return false;
  if (segments != SegmentModel::Rigid && weighting == MarkerWeighting::None) {
    if (error) *error = "weighting: the weighted and quadratic segment models need a weighting scheme, not None";
    return false;
  }
  return true;
}

MarkerMatrix segmentColumns(const MarkerMatrix& w, const std::vector<int>& columns) {
  MarkerMatrix out(w.rows(), static_cast<Eigen::Index>(columns.size()));
  for (std::size_t i = 0; i < columns.size(); ++i) out.col(static_cast<Eigen::Index>(i)) = w.col(columns[i]);
  return out;
}

namespace {

// Markers placed where the segment's rigid description puts them (NaN on frames without
// a pose): what the hinge factorization sees of a segment described by its rigid part.
MarkerMatrix rigidMarkers(const SegmentFit& fit) {
  const int frames = fit.motion.frames();
  MarkerMatrix out(3 * frames, fit.shape_in_segment.cols());
  for (int f = 0; f < frames; ++f) {
    if (!fit.motion.valid[f]) {
      out.middleRows<3>(3 * f).setConstant(std::numeric_limits<double>::quiet_NaN());
      continue;
    }
    out.middleRows<3>(3 * f) =
        (fit.motion.rotation[f] * fit.shape_in_segment).colwise() + fit.motion.translation[f];
  }
  return out;
}

void fitOneJoint(const SkeletonFitOptions& options, const MarkerMatrix& parent_w, const SegmentFit& parent,
                 const MarkerMatrix& child_w, const SegmentFit& child, const MarkerMatrix& parent_raw,
                 const MarkerMatrix& child_raw, JointResult* out) {
  if (out->joint.type == JointKind::Ball) {
    const BallSolver solver =
        options.joints == JointMethod::Factorization ? BallSolver::TotalLeastSquares : BallSolver::Score;
    BallJointFit b = fitBallJoint(parent, child, solver, options.joint);
    if (options.joints == JointMethod::Factorization && options.refine_ball_joints) {
      // The refinement starts from both closed forms and keeps the lower marker cost:
      // they converge to the same optimum when the joint is well determined, but under
      // strong soft-tissue artefact the TLS start can be far off (simulated leg, 20 mm:
      // hundreds of mm) where the SCoRE start is not.
      JointRefinementSummary from_tls, from_score;
      const BallJointFit refined_tls = refineBallJoint(parent_raw, parent, child_raw, child, b, options.refinement, &from_tls);
      const BallJointFit score = fitBallJoint(parent, child, BallSolver::Score, options.joint);
      const BallJointFit refined_score =
          refineBallJoint(parent_raw, parent, child_raw, child, score, options.refinement, &from_score);
      b = from_score.final_cost < from_tls.final_cost ? refined_score : refined_tls;
    }
    out->centre_in_parent = b.centre_in_parent;
    out->centre_in_child = b.centre_in_child;
    out->rms_gap_m = b.rms_gap_m;
    out->frames_used = b.frames_used;
    out->range_of_motion_deg = b.range_of_motion_deg;
    out->singular_values = b.singular_values;
    return;
  }
  const HingeJointFit h = options.joints == JointMethod::Factorization
                              ? fitHingeFactorization(parent_w, parent, child_w, child, options.joint)
                              : fitHingeSara(parent, child, options.joint);
  out->centre_in_parent = h.centre_in_parent;
  out->centre_in_child = h.centre_in_child;
  out->axis_in_parent = h.axis_in_parent;
  out->axis_in_child = h.axis_in_child;
  out->rms_gap_m = h.rms_gap_m;
  out->frames_used = h.frames_used;
  out->range_of_motion_deg = h.range_of_motion_deg;
  out->singular_values = h.singular_values;
}

}  // namespace

Eigen::Matrix3d pointCovarianceInSegment(const Eigen::Matrix3Xd& shape, const Eigen::VectorXd& weights,
                                         const Eigen::Vector3d& point_in_segment) {
  const Eigen::Index n = shape.cols();
  const auto weight = [&](Eigen::Index i) { return weights.size() == n ? weights(i) : 1.0; };
  double total = 0;
  Eigen::Vector3d centroid = Eigen::Vector3d::Zero();
  for (Eigen::Index i = 0; i < n; ++i) {
    if (!(weight(i) > 0) || !shape.col(i).allFinite()) continue;
    total += weight(i);
    centroid += weight(i) * shape.col(i);
  }
  if (!(total > 0)) throw std::invalid_argument("pointCovarianceInSegment: no marker with a positive weight");
  centroid /= total;
  Eigen::Matrix3d j = Eigen::Matrix3d::Zero();
  for (Eigen::Index i = 0; i < n; ++i) {
    if (!(weight(i) > 0) || !shape.col(i).allFinite()) continue;
    const Eigen::Vector3d q = shape.col(i) - centroid;
    j += weight(i) * (q.squaredNorm() * Eigen::Matrix3d::Identity() - q * q.transpose());
  }
  const Eigen::Vector3d r = point_in_segment - centroid;
  Eigen::Matrix3d rx;
  rx << 0, -r.z(), r.y(), r.z(), 0, -r.x(), -r.y(), r.x(), 0;
  return Eigen::Matrix3d::Identity() / total + rx * j.inverse() * rx.transpose();
}

Eigen::Vector3d combinePredictions(const Eigen::Vector3d& a, const Eigen::Matrix3d& cov_a, const Eigen::Vector3d& b,
                                   const Eigen::Matrix3d& cov_b) {
  const Eigen::Matrix3d info_a = cov_a.inverse(), info_b = cov_b.inverse();
  return (info_a + info_b).ldlt().solve(info_a * a + info_b * b);
}

SkeletonFit fitSkeleton(const MarkerMatrix& w, const SkeletonModel& model, const SkeletonFitOptions& options) {
  std::string error;
  if (w.rows() % 3 != 0) throw std::invalid_argument("fitSkeleton: the marker matrix must have 3 rows per frame");
  if (!model.IsValid(static_cast<int>(w.cols()), &error)) throw std::invalid_argument("skeleton model: " + error);
  if (!options.IsValid(&error)) throw std::invalid_argument("skeleton fit options: " + error);

  SkeletonFit result;
  result.frames = frameCount(w);
  RigidFitOptions rigid = options.rigid;
  rigid.weighting = options.segments == SegmentModel::Rigid ? MarkerWeighting::None : options.weighting;

  // What each joint's factorization sees of a segment: its markers with gaps filled by
  // its rigid description (Rigid, Weighted) or that rigid description itself (Quadratic).
  std::vector<MarkerMatrix> filled(model.segments.size()), raw(model.segments.size());
  for (std::size_t s = 0; s < model.segments.size(); ++s) {
    const SkeletonSegment& seg = model.segments[s];
    MarkerMatrix ws = segmentColumns(w, seg.columns);
    SegmentResult r;
    r.name = seg.name;
    try {
      r.fit = fitRigidSegment(ws, rigid, seg.rest_positions_in_segment.cols() ? &seg.rest_positions_in_segment : nullptr);
      r.rms_residual_m = r.fit.rms_residual_m;
      r.frames_dropped = r.fit.frames_dropped;
      if (options.segments == SegmentModel::Quadratic) {
        QuadraticFit q = fitQuadratic(ws, r.fit, options.quadratic);
        r.fit.motion = q.rigid_part;
        r.rms_residual_m = q.rms_residual_m;
        r.frames_dropped = r.fit.frames_dropped + q.frames_dropped;
        r.quadratic = std::move(q);
      }
    } catch (const FitError& e) {
      throw FitError("segment '" + seg.name + "': " + e.what());
    }
    filled[s] = options.segments == SegmentModel::Quadratic ? rigidMarkers(r.fit) : fillGaps(ws, r.fit);
    // The ball refinement fits the markers themselves; for the quadratic model, the
    // markers as its rigid part sees them.
    raw[s] = options.segments == SegmentModel::Quadratic ? filled[s] : std::move(ws);
    result.segments.push_back(std::move(r));
  }

  for (const SkeletonJoint& j : model.joints) {
    JointResult jr;
    jr.joint = j;
    const int p = model.segmentIndex(j.parent), c = model.segmentIndex(j.child);
    const SegmentFit& parent = result.segments[p].fit;
    const SegmentFit& child = result.segments[c].fit;
    try {
      fitOneJoint(options, filled[p], parent, filled[c], child, raw[p], raw[c], &jr);
    } catch (const FitError& e) {
      jr = JointResult{};
      jr.joint = j;
      jr.error = e.what();
    }
    try {
      jr.diagnosis = diagnoseJoint(filled[p], parent, filled[c], child, options.diagnosis);
    } catch (const FitError&) {
      // Too few shared frames for the subspace angles: the joint's own error says so.
    }
    std::vector<JointSample> samples(result.frames);
    if (jr.ok()) {
      // Each segment predicts the centre; the world position combines the two by their
      // covariances (the better-placed prediction counts more), which is the per-frame
      // least-squares estimate to first order. For 4 markers per segment at 0.5 mm noise
      // the plain midpoint would be 5-15 % further from the truth.
      const Eigen::Matrix3d cov_parent =
          pointCovarianceInSegment(parent.shape_in_segment, parent.marker_weights, jr.centre_in_parent);
      const Eigen::Matrix3d cov_child =
          pointCovarianceInSegment(child.shape_in_segment, child.marker_weights, jr.centre_in_child);
      for (int f = 0; f < result.frames; ++f) {
        if (!parent.motion.valid[f] || !child.motion.valid[f]) continue;
        JointSample& js = samples[f];
        js.valid = true;
        const Eigen::Matrix3d& rp = parent.motion.rotation[f];
        const Eigen::Matrix3d& rc = child.motion.rotation[f];
        const Eigen::Vector3d in_parent = rp * jr.centre_in_parent + parent.motion.translation[f];
        const Eigen::Vector3d in_child = rc * jr.centre_in_child + child.motion.translation[f];
        js.centre_in_world = combinePredictions(in_parent, rp * cov_parent * rp.transpose(), in_child,
                                                rc * cov_child * rc.transpose());
        js.gap_m = (in_parent - in_child).norm();
        if (j.type == JointKind::Hinge) {
          const Eigen::Vector3d a = parent.motion.rotation[f] * jr.axis_in_parent + child.motion.rotation[f] * jr.axis_in_child;
          js.axis_in_world = a.normalized();
        }
      }
    }
    result.joint_trajectories.push_back(std::move(samples));
    result.joints.push_back(std::move(jr));
  }

  // Segment lengths: from the joint where a segment is the child to each joint where it
  // is the parent, both centres expressed in that segment.
  for (const SkeletonJoint& proximal : model.joints) {
    for (std::size_t d = 0; d < model.joints.size(); ++d) {
      const SkeletonJoint& distal = model.joints[d];
      if (distal.parent != proximal.child) continue;
      std::size_t pi = 0;
      while (model.joints[pi].name != proximal.name) ++pi;
      if (!result.joints[pi].ok() || !result.joints[d].ok()) continue;
      SegmentLength len;
      len.segment = proximal.child;
      len.proximal_joint = proximal.name;
      len.distal_joint = distal.name;
      len.length_m = (result.joints[d].centre_in_parent - result.joints[pi].centre_in_child).norm();
      result.segment_lengths.push_back(len);
    }
  }
  return result;
}

}  // namespace mocap::fitting
