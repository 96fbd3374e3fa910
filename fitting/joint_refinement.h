// Maximum-likelihood refinement of a ball joint: the joint-constrained fit of both
// segments' markers.
//
// The total-least-squares and SCoRE centres (fitting/ball_joint.h) solve
// R_pf d_p + t_pf = R_cf d_c + t_cf with the per-frame poses taken as exact. They are
// not: with few markers per segment each pose carries rotation noise, and a regression
// on noisy regressors is biased (errors in variables) — most along the direction the
// motion leaves poorly determined. On the simulated jogging leg (4 markers per segment,
// 0.5 mm noise) the bias is 2-4 mm at the hip and ankle and does not shrink with more
// frames. The refinement removes it by fitting the model the markers obey:
//
//   min over d_p, d_c and per frame (R_pf, t_pf, R_cf) of
//     sum_p w_p |R_pf s_p + t_pf - x_fp|^2 + sum_c w_c |R_cf (s_c - d_c) + R_pf d_p + t_pf - x_fc|^2,
//
// the child's translation being fixed by the joint. Shapes s stay at the segment fits
// (they are determined by every frame; the gauge stays the fits'). Levenberg-Marquardt
// in Ceres; each frame's 9 parameters form one block, eliminated by the Schur
// complement, so an iteration costs O(F) and solves a 6x6 system. Started from a
// closed-form centre, it converges in a few iterations. Frames are subsampled evenly to
// at most max_frames (the joint is global: a few thousand frames determine it).
#pragma once

#include "fitting/ball_joint.h"
#include "fitting/segment_fit.h"

namespace mocap::fitting {

struct JointRefinementOptions {
  int max_frames = 4000;      // frames used, evenly spaced over the valid ones
  int max_iterations = 25;
  bool IsValid(std::string* error) const;
};

struct JointRefinementSummary {
  int frames = 0;
  int iterations = 0;
  double initial_cost = 0, final_cost = 0;  // half the weighted sum of squared residuals, m^2
  bool converged = false;
};

// parent_w, child_w: the two segments' marker matrices (3F x P, NaN gaps), the columns of
// the fits' shapes. Returns `start` with the refined centres (gap statistics recomputed
// with the fits' own poses). Throws FitError when fewer than 10 frames have both
// segments posed with >= 3 visible markers each.
BallJointFit refineBallJoint(const MarkerMatrix& parent_w, const SegmentFit& parent, const MarkerMatrix& child_w,
                             const SegmentFit& child, const BallJointFit& start,
                             const JointRefinementOptions& options = {}, JointRefinementSummary* summary = nullptr);

}  // namespace mocap::fitting
