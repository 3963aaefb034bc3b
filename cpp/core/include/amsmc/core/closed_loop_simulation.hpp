#pragma once
// An offline closed loop: a control law sampled every `sample_period_s` with a
// zero-order hold, against a plant integrated by classic RK4 with `substeps`
// sub-steps per sample. Offline tools and tests share it; the real-time loop
// does not use it (it has no clock here, only simulated time).
//
// Conventions: the plant state starts with [y, v]. The law sees the state with
// v replaced by a filtered differentiator of y (as on the paper's rig), unless
// `measure_velocity` is set. A measurement hook, when set, turns the true state
// into what the sensors report (noise, quantisation) before that. This runner
// allocates (it records every sample).

#include <functional>
#include <vector>

#include "amsmc/core/control_law.hpp"
#include "amsmc/core/filtered_differentiator.hpp"
#include "amsmc/core/septic_hermite_trajectory.hpp"

namespace amsmc {

struct ClosedLoopOptions {
  double sample_period_s = 1.0e-3;
  int substeps = 10;
  double duration_s = 1.0;
  bool measure_velocity = false;        ///< true: the law sees the true v
  double velocity_filter_tau_s = 0.002;
  int velocity_filter_order = 2;
};

template <int N, int NX>
struct ClosedLoopRecord {
  double t = 0.0;
  Eigen::Matrix<double, NX, 1> state;   ///< true plant state at t
  Reference<N> reference;               ///< y_d^(0..N) at t
  double u = 0.0;                       ///< command applied on [t, t + T)
  ControlOutput output;
  typename SlidingSurface<N>::Slopes slopes;
  Eigen::Vector2d gains;
};

template <int N, int NX>
class ClosedLoopSimulation {
 public:
  using Model = ControlAffineModel<N, NX>;
  using State = typename Model::State;
  /// dx/dt of the plant given t (s), x and u: the model itself, or a model plus a disturbance.
  using PlantDerivative = std::function<State(double, const State&, double)>;
  /// What the sensors report at t (s) given the true state.
  using Measurement = std::function<State(double, const State&)>;

  ClosedLoopSimulation(const Model& model, PlantDerivative plant, ClosedLoopOptions options)
      : model_(model), plant_(std::move(plant)), options_(options),
        velocity_(options.velocity_filter_tau_s, options.velocity_filter_order, "velocity_filter") {}

  void set_measurement(Measurement measurement) { measurement_ = std::move(measurement); }

  /// Runs `law` from x0 along `trajectory`; records one entry per sample.
  std::vector<ClosedLoopRecord<N, NX>> run(ControlLaw<N>& law, const SepticHermiteTrajectory& trajectory,
                                           const State& x0) {
    law.reset();
    velocity_.reset();
    std::vector<ClosedLoopRecord<N, NX>> records;
    const int samples = static_cast<int>(options_.duration_s / options_.sample_period_s + 0.5);
    records.reserve(samples + 1);
    State x = x0;
    const double T = options_.sample_period_s;
    for (int k = 0; k <= samples; ++k) {
      const double t = k * T;
      State measured = measurement_ ? measurement_(t, x) : x;
      const double v_estimate = velocity_.update(measured(0), k == 0 ? 0.0 : T);
      if (!options_.measure_velocity) measured(1) = k == 0 ? x(1) : v_estimate;
      ClosedLoopRecord<N, NX> r;
      r.t = t;
      r.state = x;
      r.reference = trajectory.evaluate(t).template head<N + 1>();
      r.output = law.compute(model_.evaluate(measured), r.reference, T);
      r.u = r.output.status == ControlStatus::kOk ? r.output.u : 0.0;
      r.slopes = law.surface_slopes();
      r.gains = law.adaptive_gains();
      records.push_back(r);
      if (k < samples) x = integrate(t, x, r.u, T);
    }
    return records;
  }

  /// RK4 over one sample with the input held.
  State integrate(double t, State x, double u, double T) const {
    const double h = T / options_.substeps;
    for (int i = 0; i < options_.substeps; ++i) {
      const double ti = t + i * h;
      const State k1 = plant_(ti, x, u);
      const State k2 = plant_(ti + 0.5 * h, x + 0.5 * h * k1, u);
      const State k3 = plant_(ti + 0.5 * h, x + 0.5 * h * k2, u);
      const State k4 = plant_(ti + h, x + h * k3, u);
      x += h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4);
    }
    return x;
  }

 private:
  const Model& model_;
  PlantDerivative plant_;
  Measurement measurement_;
  ClosedLoopOptions options_;
  FilteredDifferentiator velocity_;
};

}  // namespace amsmc
