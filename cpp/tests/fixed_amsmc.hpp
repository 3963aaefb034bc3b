#pragma once
// An AMSMC for n = 3 with its adaptation switched off (gamma = 0): c_hat =
// [1600, 80] (a double root at -40 rad/s), k_p = 110, k_d = 0, a wide box. The
// tests that check what one option does to U and S start from it.
#include <gtest/gtest.h>

#include <string>

#include "amsmc/core/adaptive_moving_smc.hpp"
#include "refused.hpp"

namespace amsmc::testing {

inline AdaptiveMovingSmcParameters<3> fixed_amsmc_parameters() {
  AdaptiveMovingSmcParameters<3> p;
  p.c_initial = {1600.0, 80.0};
  p.gamma_c = {0.0, 0.0};
  p.c_min = {100.0, 10.0};
  p.c_max = {1.0e5, 1000.0};
  p.c_bound = {2.0e5, 2000.0};
  p.theta_initial = {110.0, 0.0};
  p.gamma_theta = {0.0, 0.0};
  p.theta_min = {5.0, 0.0};
  p.theta_max = {1000.0, 1.0};
  p.theta_bound = 2000.0;
  return p;
}

/// Constructing AMSMC from `p` must throw std::invalid_argument naming `name`.
inline void expect_refused_by_name(const AdaptiveMovingSmcParameters<3>& p, const std::string& name) {
  expect_construction_refused<AdaptiveMovingSmc<3>>(p, name);
}

}  // namespace amsmc::testing
