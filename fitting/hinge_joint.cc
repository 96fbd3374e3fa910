#include "fitting/hinge_joint.h"

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <Eigen/Geometry>
#include <Eigen/LU>
#include <Eigen/SVD>
#include <algorithm>
#include <cmath>
#include <sstream>
#include <stdexcept>
#include <vector>

#include "fitting/factorization_math.h"
#include "fitting/joint_diagnostics.h"
#include "fitting/rigid_registration.h"

namespace mocap::fitting {

namespace {

constexpr int kMaxFactorizationFrames = 8000;


constexpr double kPi = 3.14159265358979323846;
constexpr int kMinFrames = 10;

std::string format(double value) {
  std::ostringstream s;
  s.precision(3);
  s << value;
  return s.str();
}

void checkOptions(const JointFitOptions& options, const char* function) {
  std::string error;
  if (!options.IsValid(&error)) throw std::invalid_argument(std::string(function) + ": " + error);
}

Eigen::Matrix3d rotationAboutX(double angle) {
  const double c = std::cos(angle), s = std::sin(angle);
  Eigen::Matrix3d r;
  r << 1, 0, 0, 0, c, -s, 0, s, c;
  return r;
}

// The angle phi maximising trace(Rx(phi)^T k).
double bestAngleAboutX(const Eigen::Matrix3d& k) { return std::atan2(k(2, 1) - k(1, 2), k(1, 1) + k(2, 2)); }

void checkRangeAndFrames(const char* what, int frames, double range_deg, const JointFitOptions& options) {
  if (frames < kMinFrames)
    throw FitError(std::string(what) + ": " + std::to_string(frames) + " frames are usable in both segments; at least " +
                   std::to_string(kMinFrames) + " are needed");
  if (range_deg < options.min_range_of_motion_deg)
    throw FitError(std::string(what) + ": the relative rotation covers " + format(range_deg) +
                   " deg, below min_range_of_motion_deg = " + format(options.min_range_of_motion_deg) +
                   " deg: too little motion to locate the axis");
}

// Sign rule of hinge_joint.h: flips both axes so that axis_in_parent's largest component is positive.
void orientAxes(Eigen::Vector3d* axis_in_parent, Eigen::Vector3d* axis_in_child) {
  Eigen::Index largest = 0;
  axis_in_parent->cwiseAbs().maxCoeff(&largest);
  if ((*axis_in_parent)(largest) < 0) {
    *axis_in_parent = -*axis_in_parent;
    *axis_in_child = -*axis_in_child;
  }
}

// Moves the (consistent) pair of axis points along the axis to the point nearest the
// centroid of both segments' markers. A child marker's axial coordinate relative to the
// axis point, a_c . (s - d_c), is the same in the parent's frame at every hinge angle,
// so the mean over all markers of the axial coordinates is the shift.
void moveToNearestCentroid(const SegmentFit& parent, const SegmentFit& child, HingeJointFit* fit) {
  const Eigen::Index markers = parent.shape_in_segment.cols() + child.shape_in_segment.cols();
  if (markers == 0) return;
  const double along =
      ((fit->axis_in_parent.transpose() * (parent.shape_in_segment.colwise() - fit->centre_in_parent)).sum() +
       (fit->axis_in_child.transpose() * (child.shape_in_segment.colwise() - fit->centre_in_child)).sum()) /
      static_cast<double>(markers);
  fit->centre_in_parent += along * fit->axis_in_parent;
  fit->centre_in_child += along * fit->axis_in_child;
}

void fillStatistics(const SegmentFit& parent, const SegmentFit& child, const std::vector<std::uint8_t>& use,
                    HingeJointFit* fit) {
  const SegmentMotion& p = parent.motion;
  const SegmentMotion& c = child.motion;
  double gap2 = 0.0, angle2 = 0.0;
  int frames = 0;
  for (int f = 0; f < p.frames(); ++f) {
    if (!use[f]) continue;
    gap2 += ((p.rotation[f] * fit->centre_in_parent + p.translation[f]) -
             (c.rotation[f] * fit->centre_in_child + c.translation[f]))
                .squaredNorm();
    const Eigen::Vector3d a = p.rotation[f] * fit->axis_in_parent;
    const Eigen::Vector3d b = c.rotation[f] * fit->axis_in_child;
    const double angle = std::atan2(a.cross(b).norm(), a.dot(b));
    angle2 += angle * angle;
    ++frames;
  }
  fit->frames_used = frames;
  fit->rms_gap_m = frames > 0 ? std::sqrt(gap2 / frames) : 0.0;
  fit->rms_axis_deg = frames > 0 ? std::sqrt(angle2 / frames) * 180.0 / kPi : 0.0;
}

Eigen::VectorXd markerWeights(const SegmentFit& fit, Eigen::Index markers, const char* which) {
  if (fit.marker_weights.size() == 0) return Eigen::VectorXd::Ones(markers);
  if (fit.marker_weights.size() != markers)
    throw std::invalid_argument(std::string("fitHingeFactorization: ") + which + " marker_weights has " +
                                std::to_string(fit.marker_weights.size()) + " entries for " + std::to_string(markers) +
                                " markers");
  if (!(fit.marker_weights.array() >= 0.0).all() || !fit.marker_weights.allFinite())
    throw std::invalid_argument(std::string("fitHingeFactorization: ") + which + " marker_weights must be finite and >= 0");
  return fit.marker_weights;
}

// Metric upgrade of step 4: M Q with the blocks M(:,[0 1 2]) and M(:,[0 3 4]) made
// orthonormal by upper-triangular factors that keep column 0 (the world axis) in place.
Eigen::MatrixXd upgradeHingeMotion(const Eigen::MatrixXd& m) {
  const Eigen::Index rows = m.rows();
  Eigen::MatrixXd block2(rows, 3);
  block2.col(0) = m.col(0);
  block2.rightCols(2) = m.rightCols(2);
  Eigen::Matrix3d q1 = upperTriangularFactor(solveMetricGram(m.leftCols(3)));
  Eigen::Matrix3d q2 = upperTriangularFactor(solveMetricGram(block2));
  // The Cholesky diagonals are positive, so both blocks keep column 0's sign; kept explicit
  // in case the factor's convention changes.
  if (q1(0, 0) * q2(0, 0) < 0) q2.col(0) = -q2.col(0);
  // The metric constraints leave a reflection open per block: pick the proper rotations.
  double det1 = 0.0, det2 = 0.0;
  for (Eigen::Index f = 0; f < rows / 3; ++f) {
    det1 += (m.block<3, 3>(3 * f, 0) * q1).determinant();
    det2 += (block2.middleRows<3>(3 * f) * q2).determinant();
  }
  if (det1 < 0) q1.col(2) = -q1.col(2);
  if (det2 < 0) q2.col(2) = -q2.col(2);
  Eigen::Matrix<double, 5, 5> q = Eigen::Matrix<double, 5, 5>::Zero();
  q(0, 0) = 0.5 * (q1(0, 0) + q2(0, 0));
  q.block<1, 2>(0, 1) = q1.block<1, 2>(0, 1);
  q.block<2, 2>(1, 1) = q1.block<2, 2>(1, 1);
  q.block<1, 2>(0, 3) = q2.block<1, 2>(0, 1);
  q.block<2, 2>(3, 3) = q2.block<2, 2>(1, 1);
  return m * q;
}

// Refinement of step 4: the constrained least-squares problem
//   min sum_f sum_p |R_f^(k) z_p - a_fp|^2,  R_f^(1) = R_1f,  R_f^(2) = R_1f Rx(phi_f),
// over the poses (R_1f, phi_f) and the weighted shapes z (3 x P; a = the weighted registered
// pair, so z_p = sqrt(w_p) s_p), by Gauss-Newton. Alternating Kabsch and shape updates
// converges only linearly here (measured ~0.99 per round at 0.5 mm noise: the hinge axis'
// direction inside the shapes is a slow mode), so the shape increments are solved jointly:
// per frame the 4 pose unknowns are eliminated (Schur complement), leaving a 3P x 3P system
// accumulated frame by frame. Rotating either shape about x (with the poses) is a gauge
// freedom; a tiny damping keeps the reduced system regular and takes no step along it.
class SharedAxisRefinement {
 public:
  SharedAxisRefinement(const Eigen::MatrixXd& a, int parent_markers)
      : a_(a), frames_(static_cast<int>(a.rows() / 3)), p1_(parent_markers), markers_(static_cast<int>(a.cols())),
        b_(3, markers_), jacobian_(4, 3 * markers_), shape_gradient_sum_(3 * markers_),
        reduced_(3 * markers_, 3 * markers_), rhs_(3 * markers_) {}

  // From the upgraded motion M Q: the nearest rotations, the relative angle about x and the
  // shapes that go with them; then Gauss-Newton until the cost stops falling.
  void run(const Eigen::MatrixXd& upgraded, std::vector<Eigen::Matrix3d>* r1, std::vector<double>* phi) {
    r1->resize(frames_);
    phi->resize(frames_);
    for (int i = 0; i < frames_; ++i) {
      const Eigen::Matrix3d first = projectToSO3(upgraded.block<3, 3>(3 * i, 0));
      Eigen::Matrix3d second;
      second << upgraded.block<3, 1>(3 * i, 0), upgraded.block<3, 2>(3 * i, 3);
      (*r1)[i] = first;
      (*phi)[i] = bestAngleAboutX(first.transpose() * projectToSO3(second));
    }
    Eigen::Matrix3Xd z = Eigen::Matrix3Xd::Zero(3, markers_);
    for (int i = 0; i < frames_; ++i) {
      const Eigen::Matrix3d second = (*r1)[i] * rotationAboutX((*phi)[i]);
      z.leftCols(p1_).noalias() += (*r1)[i].transpose().lazyProduct(a_.block(3 * i, 0, 3, p1_));
      z.rightCols(markers_ - p1_).noalias() += second.transpose().lazyProduct(a_.block(3 * i, p1_, 3, markers_ - p1_));
    }
    z /= frames_;

    std::vector<Eigen::Matrix3d> r1_try(frames_);
    std::vector<double> phi_try(frames_);
    Eigen::Matrix4Xd pose_step(4, frames_);
    double cost = this->cost(*r1, *phi, z);
    // Exact data leave only rounding to refine (RMS residual below 1e-10 of the data's).
    if (cost <= 1e-20 * a_.squaredNorm()) return;
    for (int iteration = 0; iteration < kMaxGaussNewtonIterations; ++iteration) {
      // Reduced system for the shape step: (F I - sum_f B_f^T A_f^-1 B_f) dz = -(g_z - sum_f B_f^T A_f^-1 g_f).
      reduced_.setIdentity();
      reduced_ *= frames_;
      rhs_.setZero();
      for (int i = 0; i < frames_; ++i) {
        linearize(i, (*r1)[i], (*phi)[i], z);
        const Eigen::LLT<Eigen::Matrix4d> llt(pose_normal_);
        Eigen::Vector4d y = pose_gradient_;
        llt.matrixL().solveInPlace(y);
        llt.matrixL().solveInPlace(jacobian_);  // L^-1 B_f
        reduced_.selfadjointView<Eigen::Lower>().rankUpdate(jacobian_.transpose(), -1.0);
        rhs_.noalias() += jacobian_.transpose() * y;
      }
      rhs_ -= shape_gradient_sum_;
      reduced_.diagonal().array() += 1e-9 * frames_;
      const Eigen::VectorXd dz = reduced_.selfadjointView<Eigen::Lower>().ldlt().solve(rhs_);
      // Back-substitution: dx_f = -A_f^-1 (g_f + B_f dz).
      for (int i = 0; i < frames_; ++i) {
        linearize(i, (*r1)[i], (*phi)[i], z);
        pose_step.col(i) = -pose_normal_.llt().solve(pose_gradient_ + jacobian_ * dz);
      }
      // Halve the step while the cost rises (never needed from the factorization's start so
      // far, kept for robustness).
      double step = 1.0, new_cost = cost;
      Eigen::Matrix3Xd z_try(3, markers_);
      for (int halving = 0; halving < 8; ++halving, step *= 0.5) {
        for (int i = 0; i < frames_; ++i) {
          r1_try[i] = (*r1)[i] * rotationFromVector(step * pose_step.col(i).head<3>());
          phi_try[i] = (*phi)[i] + step * pose_step(3, i);
        }
        z_try = z + step * Eigen::Map<const Eigen::Matrix3Xd>(dz.data(), 3, markers_);
        new_cost = this->cost(r1_try, phi_try, z_try);
        if (new_cost <= cost) break;
      }
      if (!(new_cost <= cost)) break;
      r1->swap(r1_try);
      phi->swap(phi_try);
      z = z_try;
      // Gauss-Newton converges quadratically here: a relative decrease of 1e-10 leaves
      // parameter errors of ~1e-5 of their noise.
      const bool converged = cost - new_cost <= 1e-10 * cost;
      cost = new_cost;
      if (converged) break;
    }
  }

 private:
  static constexpr int kMaxGaussNewtonIterations = 20;

  static Eigen::Matrix3d rotationFromVector(const Eigen::Vector3d& v) {
    const double angle = v.norm();
    if (angle < 1e-300) return Eigen::Matrix3d::Identity();
    return Eigen::AngleAxisd(angle, v / angle).toRotationMatrix();
  }

  static Eigen::Matrix3d cross(const Eigen::Vector3d& v) {
    Eigen::Matrix3d m;
    m << 0, -v(2), v(1), v(2), 0, -v(0), -v(1), v(0), 0;
    return m;
  }

  double cost(const std::vector<Eigen::Matrix3d>& r1, const std::vector<double>& phi, const Eigen::Matrix3Xd& z) const {
    double sum = 0.0;
    for (int i = 0; i < frames_; ++i) {
      const Eigen::Matrix3d second = r1[i] * rotationAboutX(phi[i]);
      for (int p = 0; p < markers_; ++p) {
        const Eigen::Matrix3d& r = p < p1_ ? r1[i] : second;
        sum += (r * z.col(p) - a_.block<3, 1>(3 * i, p)).squaredNorm();
      }
    }
    return sum;
  }

  // Residuals rotated into the parent's body frame (R_1f^T e: same norm), with the pose
  // perturbation R_1f exp([delta]), phi + epsilon and the shape step dz:
  //   parent p: e = z_p - b_p - [z_p]x delta + dz_p
  //   child p:  e = q_p - b_p - [q_p]x delta + (e1 x q_p) epsilon + Rx(phi) dz_p,  q_p = Rx(phi) z_p
  // with b = R_1f^T a_f. Fills A_f (pose_normal_), g_f (pose_gradient_), B_f (jacobian_)
  // and, summed over frames when called in the first pass, g_z (shape_gradient_sum_).
  void linearize(int i, const Eigen::Matrix3d& r1, double phi, const Eigen::Matrix3Xd& z) {
    if (i == 0) shape_gradient_sum_.setZero();
    const Eigen::Matrix3d rx = rotationAboutX(phi);
    b_.noalias() = r1.transpose().lazyProduct(a_.middleRows<3>(3 * i));
    pose_normal_.setZero();
    pose_gradient_.setZero();
    for (int p = 0; p < markers_; ++p) {
      const bool child = p >= p1_;
      const Eigen::Vector3d q = child ? Eigen::Vector3d(rx * z.col(p)) : Eigen::Vector3d(z.col(p));
      const Eigen::Vector3d residual = q - b_.col(p);
      Eigen::Matrix<double, 3, 4> jx;
      jx.leftCols<3>() = -cross(q);
      jx.col(3) = child ? Eigen::Vector3d(Eigen::Vector3d::UnitX().cross(q)) : Eigen::Vector3d::Zero();
      pose_normal_.noalias() += jx.transpose() * jx;
      pose_gradient_.noalias() += jx.transpose() * residual;
      if (child) {
        jacobian_.middleCols<3>(3 * p).noalias() = jx.transpose() * rx;
        shape_gradient_sum_.segment<3>(3 * p).noalias() += rx.transpose() * residual;
      } else {
        jacobian_.middleCols<3>(3 * p) = jx.transpose();
        shape_gradient_sum_.segment<3>(3 * p) += residual;
      }
    }
    // A_f is positive definite unless every marker lies on one line through the centroid.
    pose_normal_.diagonal().array() += 1e-15 * pose_normal_.trace() + 1e-300;
  }

  const Eigen::MatrixXd& a_;
  const int frames_, p1_, markers_;
  Eigen::Matrix3Xd b_;
  Eigen::Matrix<double, 4, Eigen::Dynamic> jacobian_;
  Eigen::Matrix4d pose_normal_;
  Eigen::Vector4d pose_gradient_;
  Eigen::VectorXd shape_gradient_sum_;
  Eigen::MatrixXd reduced_;
  Eigen::VectorXd rhs_;
};

}  // namespace

HingeSubspaceSplit splitHingePair(const Eigen::MatrixXd& registered_pair, int parent_markers) {
  const Eigen::Index markers = registered_pair.cols();
  if (parent_markers < 3 || markers - parent_markers < 3)
    throw std::invalid_argument("splitHingePair: each segment needs at least 3 columns");
  if (registered_pair.rows() % 3 != 0 || registered_pair.rows() < 6)
    throw std::invalid_argument("splitHingePair: the pair matrix must be 3F x P with F >= 2");
  const TruncatedSvd svd = truncatedSvdViaGram(registered_pair, 5);
  const Eigen::MatrixXd vt = svd.v.transpose();  // 5 x P
  auto leftNull = [](const Eigen::MatrixXd& vk) -> Eigen::Matrix<double, 5, 2> {
    const Eigen::JacobiSVD<Eigen::MatrixXd> s(vk, Eigen::ComputeFullU);
    return s.matrixU().rightCols<2>();
  };
  const Eigen::Matrix<double, 5, 2> null_parent = leftNull(vt.leftCols(parent_markers));
  const Eigen::Matrix<double, 5, 2> null_child = leftNull(vt.rightCols(markers - parent_markers));
  Eigen::Matrix<double, 5, 4> both;
  both << null_child, null_parent;
  const Eigen::JacobiSVD<Eigen::Matrix<double, 5, 4>> complement(both, Eigen::ComputeFullU);
  Eigen::Matrix<double, 5, 1> b = complement.matrixU().col(4);
  if (b(0) < 0) b = -b;

  HingeSubspaceSplit split;
  split.t_h.resize(5, 5);
  split.t_h << b.transpose(), null_child.transpose(), null_parent.transpose();
  const Eigen::JacobiSVD<Eigen::MatrixXd> conditioning(split.t_h);
  const Eigen::VectorXd s = conditioning.singularValues();
  if (!(s(4) > 1e-8 * s(0)))
    throw FitError("hinge factorization: the two segments' marker subspaces do not split (T_H singular, condition " +
                   format(s(0) / std::max(s(4), 1e-300)) + "): markers nearly collinear or coplanar?");
  split.shape = split.t_h * vt;
  split.motion = (registered_pair * svd.v) * split.t_h.inverse();
  split.singular_values = svd.singular_values;
  return split;
}

Eigen::Matrix<double, 5, 1> hingeNullVector(const Eigen::MatrixXd& motion, const Eigen::Matrix3Xd& centroid_gap,
                                            double length_scale_m) {
  if (motion.cols() != 5 || motion.rows() != 3 * centroid_gap.cols())
    throw std::invalid_argument("hingeNullVector: motion must be 3F x 5 and centroid_gap 3 x F");
  if (!(length_scale_m > 0.0)) throw std::invalid_argument("hingeNullVector: length_scale_m must be > 0");
  Eigen::Matrix<double, 6, 6> normal = Eigen::Matrix<double, 6, 6>::Zero();
  for (Eigen::Index f = 0; f < centroid_gap.cols(); ++f) {
    Eigen::Matrix<double, 3, 6> row;
    row << motion.block<3, 5>(3 * f, 0), centroid_gap.col(f) / length_scale_m;
    normal.noalias() += row.transpose() * row;
  }
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix<double, 6, 6>> eig(normal);
  const Eigen::Matrix<double, 6, 1> x = eig.eigenvectors().col(0);
  if (!(std::abs(x(5)) > 1e-9))
    throw FitError("hinge factorization: the null vector of [M, t2 - t1] has no finite axis point");
  return length_scale_m * x.head<5>() / -x(5);
}

HingeJointFit fitHingeFactorization(const MarkerMatrix& parent_w, const SegmentFit& parent,
                                    const MarkerMatrix& child_w, const SegmentFit& child,
                                    const JointFitOptions& options) {
  checkOptions(options, "fitHingeFactorization");
  std::vector<std::uint8_t> use = commonValidFrames(parent, child);
  const int all_frames = parent.motion.frames();
  const int p1 = static_cast<int>(parent_w.cols());
  const int p2 = static_cast<int>(child_w.cols());
  if (parent_w.rows() != 3 * all_frames || child_w.rows() != 3 * all_frames)
    throw std::invalid_argument("fitHingeFactorization: marker matrices must have 3 rows per frame of the fits (" +
                                std::to_string(3 * all_frames) + ")");
  if (parent.shape_in_segment.cols() != p1 || child.shape_in_segment.cols() != p2)
    throw std::invalid_argument("fitHingeFactorization: marker matrix columns differ from the fits' shapes");
  const Eigen::VectorXd w1 = markerWeights(parent, p1, "parent");
  const Eigen::VectorXd w2 = markerWeights(child, p2, "child");
  if ((w1.array() > 0).count() < 3 || (w2.array() > 0).count() < 3)
    throw FitError("hinge factorization: each segment needs at least 3 markers of positive weight (parent " +
                   std::to_string((w1.array() > 0).count()) + ", child " + std::to_string((w2.array() > 0).count()) +
                   ")");
  for (int f = 0; f < all_frames; ++f)
    if (use[f] && (parent_w.middleRows<3>(3 * f).hasNaN() || child_w.middleRows<3>(3 * f).hasNaN())) use[f] = 0;
  const int usable_frames = static_cast<int>(std::count(use.begin(), use.end(), 1));
  HingeJointFit fit;
  fit.range_of_motion_deg = relativeRangeOfMotionDeg(parent, child, use);
  checkRangeAndFrames("hinge factorization", usable_frames, fit.range_of_motion_deg, options);
  // The axis is global: the factorization and its shared-axis refinement (Gauss-Newton
  // over every frame, 3.7 s of 6.2 s for 100,000 frames) run on at most
  // kMaxFactorizationFrames evenly spaced frames; the statistics use every frame.
  const std::vector<std::uint8_t> all_used = use;
  if (usable_frames > kMaxFactorizationFrames) {
    const int stride = (usable_frames + kMaxFactorizationFrames - 1) / kMaxFactorizationFrames;
    for (int f = 0, k = 0; f < all_frames; ++f)
      if (use[f]) use[f] = (k++ % stride) == 0;
  }
  const int frames = static_cast<int>(std::count(use.begin(), use.end(), 1));

  // Weighted registration of each segment on its own weighted centroid.
  const Eigen::ArrayXd sw1 = w1.array().sqrt(), sw2 = w2.array().sqrt();
  Eigen::MatrixXd a(3 * frames, p1 + p2);
  Eigen::Matrix3Xd t1(3, frames), t2(3, frames);
  for (int f = 0, i = 0; f < all_frames; ++f) {
    if (!use[f]) continue;
    t1.col(i) = parent_w.middleRows<3>(3 * f) * w1 / w1.sum();
    t2.col(i) = child_w.middleRows<3>(3 * f) * w2 / w2.sum();
    a.block(3 * i, 0, 3, p1) = (parent_w.middleRows<3>(3 * f).colwise() - t1.col(i)).array().rowwise() * sw1.transpose();
    a.block(3 * i, p1, 3, p2) = (child_w.middleRows<3>(3 * f).colwise() - t2.col(i)).array().rowwise() * sw2.transpose();
    ++i;
  }
  const HingeSubspaceSplit split = splitHingePair(a, p1);
  // Square roots of Gram eigenvalues stop at ~1e-8 of the largest; |a v_i| resolves the rank gap.
  fit.singular_values = singularValuesViaGram(a, 6);

  std::vector<Eigen::Matrix3d> r1;
  std::vector<double> phi;
  SharedAxisRefinement(a, p1).run(upgradeHingeMotion(split.motion), &r1, &phi);

  // Unweighted shapes in the factorization's frames (x = the hinge axis, origins at the
  // weighted centroids), and the motion [c1 c2 c3 c4 c5] for step 5.
  // sum_f R_f^T (W_f - t_f 1^T) = sum_f R_f^T W_f - (sum_f R_f^T t_f) 1^T: no per-frame temporary.
  Eigen::Matrix3Xd s1 = Eigen::Matrix3Xd::Zero(3, p1), s2 = Eigen::Matrix3Xd::Zero(3, p2);
  Eigen::Vector3d o1 = Eigen::Vector3d::Zero(), o2 = Eigen::Vector3d::Zero();
  Eigen::MatrixXd motion(3 * frames, 5);
  for (int f = 0, i = 0; f < all_frames; ++f) {
    if (!use[f]) continue;
    const Eigen::Matrix3d second = r1[i] * rotationAboutX(phi[i]);
    s1.noalias() += r1[i].transpose().lazyProduct(parent_w.middleRows<3>(3 * f));
    s2.noalias() += second.transpose().lazyProduct(child_w.middleRows<3>(3 * f));
    o1.noalias() += r1[i].transpose() * t1.col(i);
    o2.noalias() += second.transpose() * t2.col(i);
    motion.block<3, 3>(3 * i, 0) = r1[i];
    motion.block<3, 2>(3 * i, 3) = second.rightCols<2>();
    ++i;
  }
  s1 = (s1.colwise() - o1) / frames;
  s2 = (s2.colwise() - o2) / frames;
  const double scale = jointLengthScale(parent, child, options);
  const Eigen::Matrix<double, 5, 1> d = hingeNullVector(motion, t2 - t1, scale);

  const RigidRegistration parent_from_factor = registerRigid(s1, parent.shape_in_segment, w1);
  const RigidRegistration child_from_factor = registerRigid(s2, child.shape_in_segment, w2);
  if (!parent_from_factor.ok || !child_from_factor.ok)
    throw FitError("hinge factorization: a segment's markers are collinear; its frame is not determined");
  // u1 = 0 puts the parent's point at (0, v1, w1); then u2 = u1 - alpha.
  fit.axis_in_parent = parent_from_factor.b_from_a.linear().col(0);
  fit.axis_in_child = child_from_factor.b_from_a.linear().col(0);
  fit.centre_in_parent = parent_from_factor.b_from_a * Eigen::Vector3d(0.0, d(1), d(2));
  fit.centre_in_child = child_from_factor.b_from_a * Eigen::Vector3d(-d(0), -d(3), -d(4));
  orientAxes(&fit.axis_in_parent, &fit.axis_in_child);
  moveToNearestCentroid(parent, child, &fit);
  fillStatistics(parent, child, all_used, &fit);
  return fit;
}

HingeJointFit fitHingeSara(const SegmentFit& parent, const SegmentFit& child, const JointFitOptions& options) {
  checkOptions(options, "fitHingeSara");
  const std::vector<std::uint8_t> use = commonValidFrames(parent, child);
  const int frames = static_cast<int>(std::count(use.begin(), use.end(), 1));
  HingeJointFit fit;
  fit.range_of_motion_deg = relativeRangeOfMotionDeg(parent, child, use);
  checkRangeAndFrames("SARA hinge", frames, fit.range_of_motion_deg, options);

  const SegmentMotion& p = parent.motion;
  const SegmentMotion& c = child.motion;
  Eigen::Matrix<double, 6, 6> normal = Eigen::Matrix<double, 6, 6>::Zero();
  Eigen::Matrix<double, 6, 1> rhs = Eigen::Matrix<double, 6, 1>::Zero();
  for (int f = 0; f < p.frames(); ++f) {
    if (!use[f]) continue;
    Eigen::Matrix<double, 3, 6> a;
    a << p.rotation[f], -c.rotation[f];
    normal.noalias() += a.transpose() * a;
    rhs.noalias() += a.transpose() * (c.translation[f] - p.translation[f]);
  }
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix<double, 6, 6>> eig(normal);
  const Eigen::Matrix<double, 6, 1> axis = eig.eigenvectors().col(0);
  fit.axis_in_parent = axis.head<3>().normalized();
  fit.axis_in_child = axis.tail<3>().normalized();
  // Truncated to the 5 largest: the smallest direction is the axis, along which the point is free.
  Eigen::Matrix<double, 6, 1> x = Eigen::Matrix<double, 6, 1>::Zero();
  for (int i = 1; i < 6; ++i) x += eig.eigenvectors().col(i) * (eig.eigenvectors().col(i).dot(rhs) / eig.eigenvalues()(i));
  fit.centre_in_parent = x.head<3>();
  fit.centre_in_child = x.tail<3>();
  fit.singular_values.resize(6);
  for (int i = 0; i < 6; ++i) fit.singular_values(i) = std::sqrt(std::max(0.0, eig.eigenvalues()(5 - i)));
  orientAxes(&fit.axis_in_parent, &fit.axis_in_child);
  moveToNearestCentroid(parent, child, &fit);
  fillStatistics(parent, child, use, &fit);
  return fit;
}

void hingeAxisInWorld(const HingeJointFit& joint, const SegmentFit& parent, const SegmentFit& child, int frame,
                      Eigen::Vector3d* point_in_world, Eigen::Vector3d* axis_in_world) {
  if (frame < 0 || frame >= parent.motion.frames() || frame >= child.motion.frames())
    throw std::invalid_argument("hingeAxisInWorld: frame " + std::to_string(frame) + " out of range");
  if (!parent.motion.valid[frame] || !child.motion.valid[frame])
    throw std::invalid_argument("hingeAxisInWorld: frame " + std::to_string(frame) + " is not valid in both fits");
  const SegmentMotion& p = parent.motion;
  const SegmentMotion& c = child.motion;
  if (point_in_world)
    *point_in_world = 0.5 * ((p.rotation[frame] * joint.centre_in_parent + p.translation[frame]) +
                             (c.rotation[frame] * joint.centre_in_child + c.translation[frame]));
  if (axis_in_world)
    *axis_in_world = (p.rotation[frame] * joint.axis_in_parent + c.rotation[frame] * joint.axis_in_child).normalized();
}

}  // namespace mocap::fitting
