// _smcsiso: the control core's laws of order 1..4 and an offline closed loop, bound into
// Python with nanobind for the SISO library (the smcsiso package wraps it; its docstrings
// are the reference). Nothing here computes control: the laws are the core's
// (cpp/core), built from a table of the controller file's form by the configuration
// layer (make_siso_law), so a bad parameter is refused with the controller's message.
//
//   Law<N>.from_toml(table, text, source, projection)    a law from TOML text
//   Law<N>.from_keywords(table, dict, controller, projection)  the same from dicts (source "<keywords>")
//   law.step(y, y_d, f, g_positive, g_negative, dt) -> StepResult
//   simulate<N>(law, f, g, dynamics, outputs, params, x0, reference, dt, substeps, disturbance) -> dict
//
// simulate runs the whole loop in C++ with the plant given as the addresses of C
// functions (numba @cfunc): it never calls into the interpreter, and it runs with the
// GIL released. Plant signatures (x, p and the results are arrays of float64):
//   double f(double t, const double* x, const double* p)
//   double g(double t, const double* x, const double* p, double branch)   branch = +1 or -1
//   void dynamics(double t, const double* x, double u, const double* p, double* dx)
//   void outputs(double t, const double* x, const double* p, double* y)   y, y', ..., y^(n-1)
// outputs may be 0: then y^(i) = x[i].

#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/vector.h>

#include <cmath>
#include <cstdint>
#include <limits>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

#include "amsmc/config/siso_law_config.hpp"
#include "amsmc/settings/toml_reader.hpp"

namespace nb = nanobind;
using namespace nb::literals;

namespace amsmc {
namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
using Vector = nb::ndarray<const double, nb::ndim<1>, nb::device::cpu>;
using Table = nb::ndarray<const double, nb::ndim<2>, nb::device::cpu>;

struct StepResult {
  double u = 0.0, u_unsaturated = 0.0, s = 0.0, s_dot = kNaN, g = 0.0;
  bool saturated = false;
  int status = 0;
  int slope_count = 0;
  double slopes[3] = {0.0, 0.0, 0.0};
  double gains[2] = {kNaN, kNaN};
  double integral = kNaN;  ///< super-twisting's w (units of y^(n)); NaN for the other laws
};

const char* status_text(int status) {
  switch (static_cast<ControlStatus>(status)) {
    case ControlStatus::kOk: return "ok";
    case ControlStatus::kDegenerateGain: return "degenerate-gain";
    case ControlStatus::kNonFinite: return "non-finite";
  }
  return "unknown";
}

/// A dict of keyword parameters as the TOML table {key: value}.
toml::table keywords_table(const std::string& table, const nb::dict& keywords) {
  toml::table inner;
  for (auto [key, value] : keywords) {
    const std::string name = nb::cast<std::string>(key);
    if (nb::isinstance<nb::bool_>(value)) {
      inner.insert(name, nb::cast<bool>(value));
    } else if (nb::isinstance<nb::int_>(value)) {
      inner.insert(name, nb::cast<int64_t>(value));
    } else if (nb::isinstance<nb::float_>(value)) {
      inner.insert(name, nb::cast<double>(value));
    } else if (nb::isinstance<nb::str>(value)) {
      inner.insert(name, nb::cast<std::string>(value));
    } else if (!nb::hasattr(value, "__len__") && nb::hasattr(value, "__index__")) {
      inner.insert(name, nb::cast<int64_t>(value));  // numpy's integers
    } else if (!nb::hasattr(value, "__len__") && nb::hasattr(value, "__float__")) {
      inner.insert(name, nb::cast<double>(value));  // numpy's floats of other widths
    } else {
      toml::array array;
      try {
        for (nb::handle item : nb::iter(value)) array.push_back(nb::cast<double>(item));
      } catch (const std::exception&) {
        throw ConfigError("<keywords>: " + table + "." + name + " must be a number, a string, a bool or a sequence "
                          "of numbers, got " + nb::cast<std::string>(nb::repr(value)));
      }
      inner.insert(name, std::move(array));
    }
  }
  return inner;
}

template <int N>
class Law {
 public:
  Law(std::unique_ptr<ControlLaw<N>> law, std::string table, std::string effective)
      : law_(std::move(law)), table_(std::move(table)), effective_(std::move(effective)) {}

  static Law from_toml(const std::string& table, const std::string& text, const std::string& source,
                       bool projection) {
    SisoLawOptions options;
    options.projection = projection;
    const toml::table doc = parse_toml_text(text, source);
    return Law(make_siso_law<N>(table, doc, source, options), table, siso_law_effective_toml<N>(table, doc, source));
  }
  /// `keywords` are the law's table, `controller` the [controller] keys (u_max_v, g_min).
  static Law from_keywords(const std::string& table, const nb::dict& keywords, const nb::dict& controller,
                           bool projection) {
    SisoLawOptions options;
    options.projection = projection;
    toml::table doc;
    doc.insert(table, keywords_table(table, keywords));
    doc.insert("controller", keywords_table("controller", controller));
    return Law(make_siso_law<N>(table, doc, "<keywords>", options), table,
               siso_law_effective_toml<N>(table, doc, "<keywords>"));
  }

  /// One step: the core law's compute and its state after it.
  StepResult compute(const double* y, const double* y_d, double f, double g_positive, double g_negative, double dt) {
    AffineTerms<N> terms;
    for (int i = 0; i < N; ++i) terms.output(i) = y[i];
    terms.f = f;
    terms.g_positive = g_positive;
    terms.g_negative = std::isnan(g_negative) ? g_positive : g_negative;
    Reference<N> reference;
    for (int i = 0; i <= N; ++i) reference(i) = y_d[i];
    const ControlOutput out = law_->compute(terms, reference, dt);
    StepResult r;
    r.u = out.u, r.u_unsaturated = out.u_unsaturated, r.s = out.s, r.s_dot = out.s_dot, r.g = out.g;
    r.saturated = out.saturated, r.status = static_cast<int>(out.status);
    fill_state(r);
    return r;
  }

  StepResult step(const Vector& y, const Vector& y_d, double f, double g_positive, double g_negative, double dt) {
    require_idle("step");
    if (y.shape(0) != static_cast<std::size_t>(N)) {
      throw nb::value_error(("y must hold y, y', ..., y^(n-1): " + std::to_string(N) + " values for n = " +
                             std::to_string(N) + ", got " + std::to_string(y.shape(0)))
                                .c_str());
    }
    if (y_d.shape(0) != static_cast<std::size_t>(N + 1)) {
      throw nb::value_error(("y_d must hold y_d, y_d', ..., y_d^(n): " + std::to_string(N + 1) +
                             " values for n = " + std::to_string(N) + ", got " + std::to_string(y_d.shape(0)))
                                .c_str());
    }
    double yv[N], ydv[N + 1];
    for (int i = 0; i < N; ++i) yv[i] = y(i);
    for (int i = 0; i <= N; ++i) ydv[i] = y_d(i);
    return compute(yv, ydv, f, g_positive, g_negative, dt);
  }

  void fill_state(StepResult& r) const {
    const auto slopes = law_->surface_slopes();
    r.slope_count = N - 1;
    for (int i = 0; i < N - 1; ++i) r.slopes[i] = slopes(i);
    const Eigen::Vector2d gains = law_->adaptive_gains();
    r.gains[0] = gains(0), r.gains[1] = gains(1);
    if (const auto* st = as_law<SuperTwistingSmc<N>>(*law_)) r.integral = st->integral_term();
  }

  ControlLaw<N>& law() { return *law_; }
  const std::string& table() const { return table_; }
  const std::string& effective() const { return effective_; }

  /// While a closed loop runs this law with the GIL released, no other call may touch it. The
  /// flag is read and written only with the GIL held (every bound call holds it), so a plain
  /// bool is enough; RuntimeError names the call refused.
  void require_idle(const char* what) const {
    if (busy_) {
      throw std::runtime_error(std::string(what) + ": this law is running a closed loop in another thread; "
                               "wait for closed_loop to return, or give each thread a law of its own");
    }
  }
  bool busy() const { return busy_; }
  /// Marks the law busy for its lifetime (constructed and destroyed with the GIL held).
  class Busy {
   public:
    explicit Busy(Law& law) : law_(law) {
      law_.require_idle("closed_loop");
      law_.busy_ = true;
    }
    ~Busy() { law_.busy_ = false; }
    Busy(const Busy&) = delete;
    Busy& operator=(const Busy&) = delete;

   private:
    Law& law_;
  };

 private:
  bool busy_ = false;
  std::unique_ptr<ControlLaw<N>> law_;
  std::string table_;
  std::string effective_;
};

using F = double (*)(double, const double*, const double*);
using G = double (*)(double, const double*, const double*, double);
using Dynamics = void (*)(double, const double*, double, const double*, double*);
using Outputs = void (*)(double, const double*, const double*, double*);

/// A float64 array of `shape` that owns `data` (new[]); handed to Python as numpy.
nb::ndarray<nb::numpy, double> owned(double* data, std::initializer_list<std::size_t> shape) {
  nb::capsule owner(data, [](void* p) noexcept { delete[] static_cast<double*>(p); });
  return nb::ndarray<nb::numpy, double>(data, shape, owner);
}

template <int N>
nb::dict simulate(Law<N>& law, uintptr_t f_address, uintptr_t g_address, uintptr_t dynamics_address,
                  uintptr_t outputs_address, const Vector& params, const Vector& x0, const Table& reference, double dt,
                  int substeps, const Vector& disturbance) {
  if (f_address == 0 || g_address == 0 || dynamics_address == 0) {
    throw nb::value_error("f, g and dynamics must be the addresses of compiled C functions (numba cfunc .address)");
  }
  if (!(dt > 0.0) || !std::isfinite(dt)) throw nb::value_error(("dt must be > 0 s, got " + format_value(dt)).c_str());
  if (substeps < 1) throw nb::value_error(("substeps must be >= 1, got " + std::to_string(substeps)).c_str());
  const std::size_t nx = x0.shape(0);
  if (nx < static_cast<std::size_t>(N) && outputs_address == 0) {
    throw nb::value_error("the state must hold y, ..., y^(n-1) when no outputs function is given");
  }
  if (reference.shape(1) != static_cast<std::size_t>(N + 1) || reference.shape(0) < 1) {
    throw nb::value_error(("reference must be a (samples, n + 1) table of y_d, ..., y_d^(n): n + 1 = " +
                           std::to_string(N + 1) + " columns, got " + std::to_string(reference.shape(1)))
                              .c_str());
  }
  const std::size_t samples = reference.shape(0);
  if (disturbance.shape(0) != 0 && disturbance.shape(0) != samples) {
    throw nb::value_error(("disturbance must hold one value per sample (" + std::to_string(samples) + "), got " +
                           std::to_string(disturbance.shape(0)))
                              .c_str());
  }
  const F f = reinterpret_cast<F>(f_address);
  const G g = reinterpret_cast<G>(g_address);
  const Dynamics dynamics = reinterpret_cast<Dynamics>(dynamics_address);
  const Outputs outputs = reinterpret_cast<Outputs>(outputs_address);
  std::vector<double> p(params.shape(0)), ref(samples * (N + 1)), d(samples, 0.0);
  for (std::size_t i = 0; i < p.size(); ++i) p[i] = params(i);
  for (std::size_t k = 0; k < samples; ++k) {
    for (int i = 0; i <= N; ++i) ref[k * (N + 1) + static_cast<std::size_t>(i)] = reference(k, i);
    if (disturbance.shape(0) != 0) d[k] = disturbance(k);
  }
  const std::size_t ns = N > 1 ? N - 1 : 1;
  double* t_out = new double[samples];
  double* x_out = new double[samples * nx];
  double* y_out = new double[samples * N];
  double* u_out = new double[samples];
  double* uu_out = new double[samples];
  double* s_out = new double[samples];
  double* sd_out = new double[samples];
  double* c_out = new double[samples * ns];
  double* k_out = new double[samples * 2];
  double* status_out = new double[samples];
  double* g_out = new double[samples];
  // The dict owns the arrays from here on, whatever happens below.
  nb::dict result;
  result["t"] = owned(t_out, {samples});
  result["x"] = owned(x_out, {samples, nx});
  result["y"] = owned(y_out, {samples, static_cast<std::size_t>(N)});
  result["u"] = owned(u_out, {samples});
  result["u_unsaturated"] = owned(uu_out, {samples});
  result["s"] = owned(s_out, {samples});
  result["s_dot"] = owned(sd_out, {samples});
  result["slopes"] = owned(c_out, {samples, N > 1 ? ns : 0});
  result["gains"] = owned(k_out, {samples, 2});
  result["status"] = owned(status_out, {samples});
  result["g"] = owned(g_out, {samples});
  // Everything Python owns is copied before the GIL is released: x0 too.
  std::vector<double> x(nx), k1(nx), k2(nx), k3(nx), k4(nx), tmp(nx);
  for (std::size_t i = 0; i < nx; ++i) x[i] = x0(i);
  const typename Law<N>::Busy busy(law);  // destroyed after the block below, with the GIL held again
  {
    nb::gil_scoped_release release;
    law.law().reset();
    double y[N];
    const double h = dt / substeps;
    for (std::size_t k = 0; k < samples; ++k) {
      const double t = static_cast<double>(k) * dt;
      if (outputs != nullptr) {
        outputs(t, x.data(), p.data(), y);
      } else {
        for (int i = 0; i < N; ++i) y[i] = x[static_cast<std::size_t>(i)];
      }
      const StepResult r = law.compute(y, &ref[k * (N + 1)], f(t, x.data(), p.data()), g(t, x.data(), p.data(), 1.0),
                                       g(t, x.data(), p.data(), -1.0), dt);
      const double u = r.status == 0 ? r.u : 0.0;
      t_out[k] = t;
      for (std::size_t i = 0; i < nx; ++i) x_out[k * nx + i] = x[i];
      for (int i = 0; i < N; ++i) y_out[k * N + static_cast<std::size_t>(i)] = y[i];
      u_out[k] = u, uu_out[k] = r.u_unsaturated, s_out[k] = r.s, sd_out[k] = r.s_dot;
      for (int i = 0; i < N - 1; ++i) c_out[k * ns + static_cast<std::size_t>(i)] = r.slopes[i];
      k_out[2 * k] = r.gains[0], k_out[2 * k + 1] = r.gains[1];
      status_out[k] = r.status;
      g_out[k] = r.g;
      if (k + 1 == samples) break;
      // RK4 over the sample with u (and the disturbance, in U's channel) held.
      const double v = u + d[k];
      for (int j = 0; j < substeps; ++j) {
        const double tj = t + j * h;
        dynamics(tj, x.data(), v, p.data(), k1.data());
        for (std::size_t i = 0; i < nx; ++i) tmp[i] = x[i] + 0.5 * h * k1[i];
        dynamics(tj + 0.5 * h, tmp.data(), v, p.data(), k2.data());
        for (std::size_t i = 0; i < nx; ++i) tmp[i] = x[i] + 0.5 * h * k2[i];
        dynamics(tj + 0.5 * h, tmp.data(), v, p.data(), k3.data());
        for (std::size_t i = 0; i < nx; ++i) tmp[i] = x[i] + h * k3[i];
        dynamics(tj + h, tmp.data(), v, p.data(), k4.data());
        for (std::size_t i = 0; i < nx; ++i) x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
      }
    }
  }
  return result;
}

template <int N>
void bind_order(nb::module_& m) {
  const std::string name = "Law" + std::to_string(N);
  nb::class_<Law<N>>(m, name.c_str())
      .def_static("from_toml", &Law<N>::from_toml, "table"_a, "text"_a, "source"_a = "<toml>", "projection"_a = true)
      .def_static("from_keywords", &Law<N>::from_keywords, "table"_a, "keywords"_a, "controller"_a,
                  "projection"_a = true)
      .def("step", &Law<N>::step, "y"_a, "y_d"_a, "f"_a, "g_positive"_a, "g_negative"_a = kNaN, "dt"_a)
      .def("reset", [](Law<N>& l) {
        l.require_idle("reset");
        l.law().reset();
      })
      .def_prop_ro("busy", &Law<N>::busy)
      .def_prop_ro("name", [](Law<N>& l) { return std::string(l.law().name()); })
      .def_prop_ro("table", &Law<N>::table)
      .def_prop_ro("effective_toml", &Law<N>::effective)
      .def_prop_ro("state", [](Law<N>& l) {
        l.require_idle("state");
        StepResult r;
        l.fill_state(r);
        return r;
      });
  m.def(("simulate" + std::to_string(N)).c_str(), &simulate<N>, "law"_a, "f"_a, "g"_a, "dynamics"_a, "outputs"_a,
        "params"_a, "x0"_a, "reference"_a, "dt"_a, "substeps"_a, "disturbance"_a);
  m.def(("law_keys" + std::to_string(N)).c_str(), &siso_law_keys<N>, "table"_a);
}

}  // namespace
}  // namespace amsmc

NB_MODULE(_smcsiso, m) {
  using namespace amsmc;
  m.doc() = "The control core's SISO laws of order 1..4 and a compiled closed loop (wrapped by smcsiso).";
  nb::exception<ConfigError>(m, "ConfigError", PyExc_ValueError);
  m.attr("LAW_TABLES") = siso_law_tables();

  nb::class_<StepResult>(m, "StepResult")
      .def_ro("u", &StepResult::u)
      .def_ro("u_unsaturated", &StepResult::u_unsaturated)
      .def_ro("s", &StepResult::s)
      .def_ro("s_dot", &StepResult::s_dot)
      .def_ro("g", &StepResult::g)
      .def_ro("saturated", &StepResult::saturated)
      .def_ro("integral", &StepResult::integral)
      .def_prop_ro("status", [](const StepResult& r) { return std::string(status_text(r.status)); })
      .def_prop_ro("slopes",
                   [](const StepResult& r) {
                     std::vector<double> v(r.slopes, r.slopes + r.slope_count);
                     return v;
                   })
      .def_prop_ro("gains", [](const StepResult& r) { return std::vector<double>{r.gains[0], r.gains[1]}; })
      .def("__repr__", [](const StepResult& r) {
        return "StepResult(u=" + format_value(r.u) + ", s=" + format_value(r.s) + ", status=" + status_text(r.status) +
               ")";
      });
  bind_order<1>(m);
  bind_order<2>(m);
  bind_order<3>(m);
  bind_order<4>(m);

  // The project's C++ electropneumatic model (eqs. 31-41), from a controller file's
  // [model], for checking a plant written in Python against it.
  nb::class_<PneumaticControlModel>(m, "PneumaticModel")
      .def_static("from_controller_file",
                  [](const std::string& path) { return PneumaticControlModel(load_controller_config(path).model); })
      .def("evaluate",
           [](const PneumaticControlModel& model, const Vector& x) {
             PneumaticControlModel::State s;
             for (int i = 0; i < 4; ++i) s(i) = x(static_cast<std::size_t>(i));
             const AffineTerms<3> t = model.evaluate(s);
             return std::vector<double>{t.output(0), t.output(1), t.output(2), t.f, t.g_positive, t.g_negative};
           })
      .def("derivative", [](const PneumaticControlModel& model, const Vector& x, double u) {
        PneumaticControlModel::State s;
        for (int i = 0; i < 4; ++i) s(i) = x(static_cast<std::size_t>(i));
        const PneumaticControlModel::State d = model.state_derivative(s, u);
        return std::vector<double>{d(0), d(1), d(2), d(3)};
      });
}
