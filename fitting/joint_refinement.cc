#include "fitting/joint_refinement.h"

#include <ceres/ceres.h>
#include <ceres/rotation.h>

#include <array>
#include <cmath>
#include <stdexcept>
#include <vector>

namespace mocap::fitting {

bool JointRefinementOptions::IsValid(std::string* error) const {
  if (max_frames < 10) {
    if (error) *error = "JointRefinementOptions.max_frames: expected at least 10, got " + std::to_string(max_frames);
    return false;
  }
  if (max_iterations < 1 || max_iterations > 1000) {
    if (error) *error = "JointRefinementOptions.max_iterations: expected 1 to 1000, got " + std::to_string(max_iterations);
    return false;
  }
  return true;
}

namespace {

// One frame: parameters x = (rotation increment of the parent, its translation, rotation
// increment of the child) and d = (d_p, d_c). Rotations are R0 exp([delta]).
struct FrameCost {
  Eigen::Matrix3d parent_r0, child_r0;
  std::vector<double> parent_x, parent_s, parent_w;  // 3 per marker; w: sqrt weight per marker
  std::vector<double> child_x, child_s, child_w;

  template <typename T>
  static void rotate(const Eigen::Matrix3d& r0, const T* delta, const T* v, T* out) {
    T tmp[3];
    ceres::AngleAxisRotatePoint(delta, v, tmp);
    for (int i = 0; i < 3; ++i) out[i] = T(r0(i, 0)) * tmp[0] + T(r0(i, 1)) * tmp[1] + T(r0(i, 2)) * tmp[2];
  }

  template <typename T>
  bool operator()(T const* const* params, T* residuals) const {
    const T* x = params[0];
    const T* d = params[1];
    const T* dp = x;
    const T* tp = x + 3;
    const T* dc = x + 6;
    std::size_t r = 0;
    for (std::size_t i = 0; i < parent_w.size(); ++i) {
      const T s[3] = {T(parent_s[3 * i]), T(parent_s[3 * i + 1]), T(parent_s[3 * i + 2])};
      T p[3];
      rotate(parent_r0, dp, s, p);
      for (int a = 0; a < 3; ++a) residuals[r++] = T(parent_w[i]) * (p[a] + tp[a] - T(parent_x[3 * i + a]));
    }
    // Where the joint centre is in world, by the parent.
    T centre[3];
    rotate(parent_r0, dp, d, centre);
    for (int a = 0; a < 3; ++a) centre[a] += tp[a];
    for (std::size_t i = 0; i < child_w.size(); ++i) {
      const T s[3] = {T(child_s[3 * i]) - d[3], T(child_s[3 * i + 1]) - d[4], T(child_s[3 * i + 2]) - d[5]};
      T p[3];
      rotate(child_r0, dc, s, p);
      for (int a = 0; a < 3; ++a) residuals[r++] = T(child_w[i]) * (p[a] + centre[a] - T(child_x[3 * i + a]));
    }
    return true;
  }
};

// Visible markers of one segment at a frame into the cost's arrays; returns their count.
int gather(const MarkerMatrix& w, const SegmentFit& fit, int frame, std::vector<double>* x, std::vector<double>* s,
           std::vector<double>* sw) {
  for (Eigen::Index p = 0; p < w.cols(); ++p) {
    const Eigen::Vector3d v = w.block<3, 1>(3 * frame, p);
    const double weight = fit.marker_weights.size() == w.cols() ? fit.marker_weights(p) : 1.0;
    if (!v.allFinite() || !(weight > 0) || !fit.shape_in_segment.col(p).allFinite()) continue;
    for (int a = 0; a < 3; ++a) {
      x->push_back(v(a));
      s->push_back(fit.shape_in_segment(a, p));
    }
    sw->push_back(std::sqrt(weight));
  }
  return static_cast<int>(sw->size());
}

}  // namespace

BallJointFit refineBallJoint(const MarkerMatrix& parent_w, const SegmentFit& parent, const MarkerMatrix& child_w,
                             const SegmentFit& child, const BallJointFit& start, const JointRefinementOptions& options,
                             JointRefinementSummary* summary) {
  std::string error;
  if (!options.IsValid(&error)) throw std::invalid_argument(error);
  const int frames = parent.motion.frames();
  if (child.motion.frames() != frames || frameCount(parent_w) != frames || frameCount(child_w) != frames ||
      parent_w.cols() != parent.shape_in_segment.cols() || child_w.cols() != child.shape_in_segment.cols())
    throw std::invalid_argument("refineBallJoint: marker matrices and fits disagree in frames or markers");

  std::vector<int> usable;
  for (int f = 0; f < frames; ++f)
    if (parent.motion.valid[f] && child.motion.valid[f]) usable.push_back(f);
  const std::size_t stride = usable.size() > static_cast<std::size_t>(options.max_frames)
                                 ? (usable.size() + options.max_frames - 1) / options.max_frames
                                 : 1;

  double d[6];
  for (int a = 0; a < 3; ++a) {
    d[a] = start.centre_in_parent(a);
    d[3 + a] = start.centre_in_child(a);
  }
  std::vector<std::array<double, 9>> x;
  x.reserve(usable.size() / stride + 1);
  ceres::Problem::Options problem_options;
  ceres::Problem problem(problem_options);
  for (std::size_t i = 0; i < usable.size(); i += stride) {
    const int f = usable[i];
    auto* cost = new FrameCost;
    cost->parent_r0 = parent.motion.rotation[f];
    cost->child_r0 = child.motion.rotation[f];
    const int np = gather(parent_w, parent, f, &cost->parent_x, &cost->parent_s, &cost->parent_w);
    const int nc = gather(child_w, child, f, &cost->child_x, &cost->child_s, &cost->child_w);
    if (np < 3 || nc < 3) {
      delete cost;
      continue;
    }
    x.push_back({0, 0, 0, parent.motion.translation[f].x(), parent.motion.translation[f].y(),
                 parent.motion.translation[f].z(), 0, 0, 0});
    auto* fn = new ceres::DynamicAutoDiffCostFunction<FrameCost, 9>(cost);
    fn->AddParameterBlock(9);
    fn->AddParameterBlock(6);
    fn->SetNumResiduals(3 * (np + nc));
    problem.AddResidualBlock(fn, nullptr, x.back().data(), d);
  }
  if (x.size() < 10)
    throw FitError("ball joint refinement: " + std::to_string(x.size()) +
                   " frames have both segments posed with 3 or more visible markers; at least 10 are needed");

  ceres::Solver::Options solver_options;
  solver_options.linear_solver_type = ceres::DENSE_SCHUR;
  solver_options.max_num_iterations = options.max_iterations;
  solver_options.function_tolerance = 1e-12;
  solver_options.gradient_tolerance = 1e-14;
  solver_options.parameter_tolerance = 1e-12;
  solver_options.logging_type = ceres::SILENT;
  solver_options.minimizer_progress_to_stdout = false;
  ceres::Solver::Summary solver_summary;
  ceres::Solve(solver_options, &problem, &solver_summary);

  BallJointFit out = start;
  out.centre_in_parent = Eigen::Vector3d(d[0], d[1], d[2]);
  out.centre_in_child = Eigen::Vector3d(d[3], d[4], d[5]);
  double gap2 = 0;
  int n = 0;
  for (int f : usable) {
    gap2 += ((parent.motion.rotation[f] * out.centre_in_parent + parent.motion.translation[f]) -
             (child.motion.rotation[f] * out.centre_in_child + child.motion.translation[f]))
                .squaredNorm();
    ++n;
  }
  out.rms_gap_m = n ? std::sqrt(gap2 / n) : 0.0;
  if (summary) {
    summary->frames = static_cast<int>(x.size());
    summary->iterations = static_cast<int>(solver_summary.iterations.size());
    summary->initial_cost = solver_summary.initial_cost;
    summary->final_cost = solver_summary.final_cost;
    summary->converged = solver_summary.termination_type == ceres::CONVERGENCE;
  }
  return out;
}

}  // namespace mocap::fitting
