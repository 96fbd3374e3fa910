#include "fitting/factorization_math.h"

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <Eigen/SVD>
#include <algorithm>
#include <cmath>
#include <stdexcept>

namespace mocap::fitting {

Eigen::Matrix3d projectToSO3(const Eigen::Matrix3d& m) {
  Eigen::JacobiSVD<Eigen::Matrix3d> svd(m, Eigen::ComputeFullU | Eigen::ComputeFullV);
  Eigen::Matrix3d d = Eigen::Matrix3d::Identity();
  d(2, 2) = (svd.matrixU() * svd.matrixV().transpose()).determinant() < 0 ? -1.0 : 1.0;
  return svd.matrixU() * d * svd.matrixV().transpose();
}

namespace {

// Coefficients of the 6 unknowns (g00 g01 g02 g11 g12 g22) in a^T G b.
Eigen::Matrix<double, 1, 6> gramRow(const Eigen::Vector3d& a, const Eigen::Vector3d& b) {
  Eigen::Matrix<double, 1, 6> r;
  r << a(0) * b(0), a(0) * b(1) + a(1) * b(0), a(0) * b(2) + a(2) * b(0), a(1) * b(1),
      a(1) * b(2) + a(2) * b(1), a(2) * b(2);
  return r;
}

Eigen::Matrix3d clippedEigen(const Eigen::Matrix3d& g, double min_eigenvalue, bool sqrt_values) {
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eig(0.5 * (g + g.transpose()));
  Eigen::Vector3d values = eig.eigenvalues().cwiseMax(min_eigenvalue);
  if (sqrt_values) values = values.cwiseSqrt();
  return eig.eigenvectors() * values.asDiagonal() * eig.eigenvectors().transpose();
}

}  // namespace

Eigen::Matrix3d solveMetricGram(const Eigen::MatrixXd& m, const std::vector<std::uint8_t>& use) {
  if (m.cols() != 3 || m.rows() % 3 != 0) throw std::invalid_argument("solveMetricGram: m must be 3F x 3");
  const Eigen::Index frames = m.rows() / 3;
  if (!use.empty() && static_cast<Eigen::Index>(use.size()) != frames)
    throw std::invalid_argument("solveMetricGram: use must have one entry per frame");
  // Accumulate the 6x6 normal equations: memory independent of F.
  Eigen::Matrix<double, 6, 6> ata = Eigen::Matrix<double, 6, 6>::Zero();
  Eigen::Matrix<double, 6, 1> atb = Eigen::Matrix<double, 6, 1>::Zero();
  for (Eigen::Index f = 0; f < frames; ++f) {
    if (!use.empty() && !use[f]) continue;
    const Eigen::Matrix3d block = m.middleRows<3>(3 * f);
    for (int i = 0; i < 3; ++i) {
      for (int j = i; j < 3; ++j) {
        const Eigen::Matrix<double, 1, 6> row = gramRow(block.row(i).transpose(), block.row(j).transpose());
        ata.noalias() += row.transpose() * row;
        if (i == j) atb += row.transpose();
      }
    }
  }
  const Eigen::Matrix<double, 6, 1> g = ata.ldlt().solve(atb);
  Eigen::Matrix3d out;
  out << g(0), g(1), g(2), g(1), g(3), g(4), g(2), g(4), g(5);
  return out;
}

Eigen::Matrix3d symmetricSqrt(const Eigen::Matrix3d& g, double min_eigenvalue) {
  return clippedEigen(g, min_eigenvalue, true);
}

Eigen::Matrix3d upperTriangularFactor(const Eigen::Matrix3d& g, double min_eigenvalue) {
  const Eigen::Matrix3d pd = clippedEigen(g, min_eigenvalue, false);
  Eigen::Matrix3d j = Eigen::Matrix3d::Zero();
  j(0, 2) = j(1, 1) = j(2, 0) = 1.0;
  const Eigen::Matrix3d l = (j * pd * j).llt().matrixL();
  return j * l * j;  // J L J is upper triangular and (J L J)(J L J)^T = J (J G J) J = G
}

TruncatedSvd truncatedSvdViaGram(const Eigen::MatrixXd& a, int k) {
  const Eigen::Index n = a.cols();
  if (k < 1 || k > n) throw std::invalid_argument("truncatedSvdViaGram: rank out of range");
  const Eigen::MatrixXd gram = a.transpose() * a;
  Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> eig(gram);
  TruncatedSvd out;
  const Eigen::Index m = std::min<Eigen::Index>(a.rows(), n);
  out.singular_values.resize(m);
  for (Eigen::Index i = 0; i < m; ++i) out.singular_values(i) = std::sqrt(std::max(0.0, eig.eigenvalues()(n - 1 - i)));
  out.v.resize(n, k);
  out.s.resize(k);
  for (int i = 0; i < k; ++i) {
    out.v.col(i) = eig.eigenvectors().col(n - 1 - i);
    out.s(i) = out.singular_values(i);
  }
  out.u = a * out.v;
  for (int i = 0; i < k; ++i) out.u.col(i) /= std::max(out.s(i), 1e-300);
  return out;
}

}  // namespace mocap::fitting
