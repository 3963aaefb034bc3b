#pragma once
// One step of recursive least squares with exponential forgetting and a
// covariance bounded by its prior: the estimator both online fits share
// (InertiaEstimator, DeadTimeEstimator).
//
//     r = y - phi' theta,   k = P phi / (lambda + phi' P phi)
//     theta += k r,         P = (P - k phi' P) / lambda
// then P is made exactly symmetric and, whenever a diagonal entry exceeds
// its prior, scaled back as a whole (a long spell of one-sided or no
// excitation cannot wind it up). The residuals' variance is tracked over the
// same memory (weight 1 - lambda): it scales P into theta's covariance.
//
// No allocation: fixed-size Eigen types only.

#include <Eigen/Dense>

namespace amsmc {

/// Returns the a-priori residual r.
template <int N>
double rls_update(Eigen::Matrix<double, N, 1>& theta, Eigen::Matrix<double, N, N>& cov,
                  const Eigen::Matrix<double, N, 1>& phi, double y, double forget,
                  const Eigen::Matrix<double, N, 1>& prior_diagonal, double& residual_var) {
  const Eigen::Matrix<double, N, 1> pw = cov * phi;
  const Eigen::Matrix<double, N, 1> k = pw / (forget + phi.dot(pw));
  const double residual = y - phi.dot(theta);
  theta += k * residual;
  residual_var += (1.0 - forget) * (residual * residual - residual_var);
  cov = (cov - k * pw.transpose()) / forget;
  cov = 0.5 * (cov + cov.transpose());
  const double excess = (cov.diagonal().array() / prior_diagonal.array()).maxCoeff();
  if (excess > 1.0) cov /= excess;
  return residual;
}

}  // namespace amsmc
