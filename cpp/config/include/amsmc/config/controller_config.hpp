#pragma once
// Loading the controller configuration (TOML) into the core's parameter
// structs. This layer knows files and keys; the core knows neither.
//
// Every error is a ConfigError whose message names the file, the key and the
// offending value, e.g.
//   config/x.toml: amsmc.gamma_c[1] must be >= 0, got -3

#include <limits>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

#include "amsmc/core/adaptive_moving_smc.hpp"
#include "amsmc/core/backstepping.hpp"
#include "amsmc/core/dead_time_estimator.hpp"
#include "amsmc/core/inertia_estimator.hpp"
#include "amsmc/core/oscillation_backoff.hpp"
#include "amsmc/core/paper_amsmc.hpp"
#include "amsmc/core/passivity_based_control.hpp"
#include "amsmc/core/pneumatic_control_model.hpp"
#include "amsmc/core/septic_hermite_trajectory.hpp"
#include "amsmc/core/sliding_mode_laws.hpp"
#include "amsmc/settings/config_error.hpp"

namespace amsmc {

/// The laws this build offers, by their configuration names.
inline const std::vector<std::string>& law_names() {
  static const std::vector<std::string> names = {"smc",         "smc-boundary", "super-twisting", "amsmc",
                                                   "amsmc-paper", "backstepping", "passivity"};
  return names;
}

/// "smc, smc-boundary, ..., passivity": the names for messages.
inline std::string law_list(const std::string& last_separator = ", ") {
  std::string list;
  const auto& names = law_names();
  for (std::size_t i = 0; i < names.size(); ++i) {
    list += (i == 0 ? "" : (i + 1 == names.size() ? last_separator : ", ")) + names[i];
  }
  return list;
}

struct VelocityEstimatorParameters {
  double tau_s = 0.002;              ///< filtered differentiator of position
  int order = 2;
  double pressure_filter_tau_s = 0.0;  ///< first-order low-pass of both pressures, 0 = none
};

/// Everything the controller needs, for the pneumatic model (n = 3).
struct ControllerConfig {
  std::string source;                 ///< the file it came from
  std::string law = "amsmc";
  double u_max_v = 10.0;
  double safe_command_v = 0.0;
  double g_min = 1.0e-6;              ///< |g| below this is degenerate (every law's common.g_min)
  PneumaticParameters model;
  /// model.valve.max_relative_fit_error as the identification wrote it (NaN: not given); a record only.
  double model_fit_error = std::numeric_limits<double>::quiet_NaN();
  Eigen::Vector2d surface_c = Eigen::Vector2d::Zero();  ///< [surface].c: a fixed-surface law's c unless it has its own
  VelocityEstimatorParameters velocity;
  InertiaEstimatorParameters inertia;  ///< [estimator] inertia_*: the model's mass online
  DeadTimeEstimatorParameters dead_time;  ///< [estimator] dead_time_*: the loop's dead time online
  OscillationBackoffParameters backoff;   ///< [estimator] oscillation_*: the loop's gain bound from its limit cycle
  ClassicSmcParameters<3> smc;
  BoundaryLayerSmcParameters<3> smc_boundary;
  SuperTwistingParameters<3> super_twisting;
  AdaptiveMovingSmcParameters<3> amsmc;
  PaperAmsmcParameters<3> amsmc_paper;
  BacksteppingParameters<3> backstepping;
  PassivityParameters passivity;
};

/// Reads and validates `path`, a whole controller file (load_process_config's
/// checks: unknown keys refused too); every law is constructed once so that a
/// bad gain of any law, not only the selected one, is refused at load.
ControllerConfig load_controller_config(const std::string& path);

/// A fresh law instance by name (one of law_names()).
std::unique_ptr<ControlLaw<3>> make_law(const ControllerConfig& config, const std::string& law);

/// Knots from a trajectory TOML file: `knots = [[t, y, v, a, j], ...]`.
std::vector<TrajectoryKnot> load_trajectory_knots(const std::string& path);

}  // namespace amsmc
