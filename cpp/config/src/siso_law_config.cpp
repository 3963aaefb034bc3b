#include "amsmc/config/siso_law_config.hpp"

#include <algorithm>
#include <deque>
#include <map>
#include <mutex>

#include "amsmc/config/parameter_keys.hpp"
#include "amsmc/config/process_config.hpp"
#include "amsmc/settings/schema.hpp"

namespace amsmc {

const std::vector<std::string>& siso_law_tables() {
  static const std::vector<std::string> tables = {"smc",         "smc_boundary", "super_twisting",
                                                  "amsmc_paper", "amsmc",        "backstepping"};
  return tables;
}

namespace {

/// Every law's parameters for order N, and the settings they share: the Root the
/// SISO schema fills. Default-constructed, it holds the core's defaults.
template <int N>
struct SisoLaws {
  CommonLawParameters common;
  ClassicSmcParameters<N> smc;
  BoundaryLayerSmcParameters<N> smc_boundary;
  SuperTwistingParameters<N> super_twisting;
  PaperAmsmcParameters<N> amsmc_paper;
  AdaptiveMovingSmcParameters<N> amsmc;
  BacksteppingParameters<N> backstepping;
  SisoLaws() {
    using Slopes = typename SlidingSurface<N>::Slopes;
    smc.c = smc_boundary.smc.c = super_twisting.c = Slopes::Zero();  // required keys
    amsmc.c_initial = amsmc.gamma_c = amsmc.c_min = amsmc.c_max = amsmc.c_bound = Slopes::Zero();
  }
};

/// Unit text of y^(k) for an output y of any unit: "y", "y/s", "y/s^2", ...
std::string y_unit(int k) { return k == 0 ? "y" : k == 1 ? "y/s" : "y/s^" + std::to_string(k); }
std::string per_s(int k) { return k == 1 ? "1/s" : "1/s^" + std::to_string(k); }

/// Stable storage for the generated unit texts (Key holds const char*).
const char* keep(const std::string& text) {
  static std::deque<std::string> texts;
  static std::mutex guard;
  const std::lock_guard<std::mutex> lock(guard);
  texts.push_back(text);
  return texts.back().c_str();
}

template <int N>
class Builder {
 public:
  using R = SisoLaws<N>;
  using K = Key<R>;
  std::vector<K> keys;

  /// The controller schema's key `name`, with the SISO schema's `count`, `unit` and accessor.
  K& adopt(const char* name) {
    const auto& schema = controller_schema();
    const int i = schema.index(name);
    if (i < 0) throw std::logic_error(std::string("no controller key ") + name);
    const Key<ProcessConfig>& from = schema.keys()[static_cast<std::size_t>(i)];
    K k;
    k.name = from.name, k.kind = from.kind, k.count = from.count, k.unit = from.unit, k.description = from.description;
    k.range = from.range, k.choices = from.choices, k.required = from.required, k.change = from.change;
    k.conditions = from.conditions;
    keys.push_back(k);
    return keys.back();
  }
  K& number(const char* name, const std::string& unit, double* (*at)(R&, int)) {
    K& k = adopt(name);
    k.unit = keep(unit), k.number = at;
    return k;
  }
  /// An array of the surface's slopes c_1..c_{n-1} (units 1/s^(n-1), ..., 1/s when `slope_units`).
  K& slopes(const char* name, bool slope_units, double* (*at)(R&, int)) {
    std::string unit;
    for (int i = 0; slope_units && i < N - 1; ++i) unit += (i ? ", " : "") + per_s(N - 1 - i);
    K& k = number(name, unit, at);
    k.count = N - 1;
    k.required = k.required && N > 1;  // for n = 1 the arrays are empty
    return k;
  }
};

template <int N>
std::vector<Key<SisoLaws<N>>> table_keys(const std::string& table) {
  using R = SisoLaws<N>;
  Builder<N> b;
  b.number("controller.u_max_v", "units of U", [](R& r, int) { return &r.common.u_max; }).description =
      "saturation of the command: |U| <= u_max_v";
  b.number("controller.g_min", y_unit(N) + " per unit of U", [](R& r, int) { return &r.common.g_min; }).description =
      "|g| below this is degenerate (Assumption 2): the step returns U = 0 with status degenerate-gain";
  const std::string s_unit = y_unit(N - 1), yn = y_unit(N);
  if (table == "smc") {
    b.slopes("smc.c", true, [](R& r, int i) { return &r.smc.c(i); }).required = N > 1;
    b.number("smc.eta", yn, [](R& r, int) { return &r.smc.eta; });
  } else if (table == "smc_boundary") {
    b.slopes("smc_boundary.c", true, [](R& r, int i) { return &r.smc_boundary.smc.c(i); }).required = N > 1;
    b.number("smc_boundary.eta", yn, [](R& r, int) { return &r.smc_boundary.smc.eta; });
    b.number("smc_boundary.boundary_width", s_unit, [](R& r, int) { return &r.smc_boundary.boundary_width; });
  } else if (table == "super_twisting") {
    b.slopes("super_twisting.c", true, [](R& r, int i) { return &r.super_twisting.c(i); }).required = N > 1;
    b.number("super_twisting.lambda", "(" + yn + ")/(" + s_unit + ")^(1/2)",
             [](R& r, int) { return &r.super_twisting.lambda; });
    b.number("super_twisting.alpha", y_unit(N + 1), [](R& r, int) { return &r.super_twisting.alpha; });
  } else if (table == "amsmc_paper") {
    b.slopes("amsmc_paper.c_initial", true, [](R& r, int i) { return &r.amsmc_paper.c_initial(i); });
    b.slopes("amsmc_paper.gamma_c", false, [](R& r, int i) { return &r.amsmc_paper.gamma_c(i); });
    b.slopes("amsmc_paper.c_min", true, [](R& r, int i) { return &r.amsmc_paper.c_min(i); });
    b.slopes("amsmc_paper.c_bound", true, [](R& r, int i) { return &r.amsmc_paper.c_bound(i); });
    b.number("amsmc_paper.theta_initial", "1/s, -", [](R& r, int i) { return &r.amsmc_paper.theta_initial(i); });
    b.number("amsmc_paper.gamma_k", "", [](R& r, int) { return &r.amsmc_paper.gamma_k; });
    b.number("amsmc_paper.theta_bound", "", [](R& r, int) { return &r.amsmc_paper.theta_bound; });
    b.number("amsmc_paper.s_dot_filter_tau_s", "s", [](R& r, int) { return &r.amsmc_paper.s_dot_filter_tau_s; });
    b.adopt("amsmc_paper.s_dot_filter_order").integer = [](R& r) { return &r.amsmc_paper.s_dot_filter_order; };
  } else if (table == "amsmc") {
    b.slopes("amsmc.c_initial", true, [](R& r, int i) { return &r.amsmc.c_initial(i); });
    b.slopes("amsmc.gamma_c", false, [](R& r, int i) { return &r.amsmc.gamma_c(i); });
    b.slopes("amsmc.c_min", true, [](R& r, int i) { return &r.amsmc.c_min(i); });
    b.slopes("amsmc.c_max", true, [](R& r, int i) { return &r.amsmc.c_max(i); });
    b.slopes("amsmc.c_bound", true, [](R& r, int i) { return &r.amsmc.c_bound(i); });
    b.number("amsmc.theta_initial", "1/s, -", [](R& r, int i) { return &r.amsmc.theta_initial(i); });
    b.number("amsmc.gamma_theta", "", [](R& r, int i) { return &r.amsmc.gamma_theta(i); });
    b.number("amsmc.theta_min", "1/s, -", [](R& r, int i) { return &r.amsmc.theta_min(i); });
    b.number("amsmc.theta_max", "1/s, -", [](R& r, int i) { return &r.amsmc.theta_max(i); });
    b.number("amsmc.theta_bound", "", [](R& r, int) { return &r.amsmc.theta_bound; });
    b.number("amsmc.s_dot_filter_tau_s", "s", [](R& r, int) { return &r.amsmc.s_dot_filter_tau_s; });
    b.adopt("amsmc.s_dot_filter_order").integer = [](R& r) { return &r.amsmc.s_dot_filter_order; };
    b.number("amsmc.leakage_c", "1/s", [](R& r, int) { return &r.amsmc.leakage_c; });
    b.number("amsmc.leakage_theta", "1/s", [](R& r, int) { return &r.amsmc.leakage_theta; });
    b.number("amsmc.theta_normalisation", "units of Psi", [](R& r, int) { return &r.amsmc.theta_normalisation; });
    b.number("amsmc.c_normalisation", "units of (e', ..., e^(n-1))",
             [](R& r, int) { return &r.amsmc.c_normalisation; });
    {
      Key<R>& k = b.adopt("amsmc.saturated_adaptation");
      k.get_choice = [](const R& r) { return static_cast<int>(r.amsmc.saturated_adaptation); };
      k.set_choice = [](R& r, int i) { r.amsmc.saturated_adaptation = static_cast<SaturatedAdaptation>(i); };
    }
    b.number("amsmc.disturbance_observer_rad_s", "rad/s",
             [](R& r, int) { return &r.amsmc.disturbance_observer_rad_s; });
    b.number("amsmc.disturbance_observer_limit", s_unit,
             [](R& r, int) { return &r.amsmc.disturbance_observer_limit; });
  } else if (table == "backstepping") {
    Key<R>& k = b.number("backstepping.k", "1/s", [](R& r, int i) { return &r.backstepping.k(i); });
    k.count = N;
    b.number("backstepping.rho", yn, [](R& r, int) { return &r.backstepping.rho; });
    b.number("backstepping.epsilon", s_unit, [](R& r, int) { return &r.backstepping.epsilon; });
  } else {
    std::string names;
    for (const std::string& t : siso_law_tables()) names += (names.empty() ? "" : ", ") + t;
    throw ConfigError("unknown law table [" + table + "]: expected one of " + names);
  }
  return b.keys;
}

template <int N>
const Schema<SisoLaws<N>>& schema_of(const std::string& table) {
  static std::map<std::string, Schema<SisoLaws<N>>> schemas;
  static std::mutex guard;
  const std::lock_guard<std::mutex> lock(guard);
  auto it = schemas.find(table);
  if (it == schemas.end()) {
    it = schemas.emplace(table, Schema<SisoLaws<N>>("law table of order " + std::to_string(N), "python -m smcsiso",
                                                    table_keys<N>(table)))
             .first;
  }
  return it->second;
}

/// "<source>:<line>:<column>: " of the key a constructor's message starts with, when `doc` gave it.
std::string where(const toml::table& doc, const std::string& source, const std::string& message) {
  const std::size_t end = message.find_first_of(" [/");
  const toml::node* node = doc.at_path(message.substr(0, end)).node();
  return node != nullptr ? located(source, node->source()) : source + ": ";
}

/// The law's table and [controller]'s shared keys of `doc` read into `laws` (unknown keys
/// of the table refused); `provenance` says which came from `doc`.
template <int N>
void read_law(const std::string& table, const toml::table& doc, const std::string& source, SisoLaws<N>& laws,
              std::vector<Provenance>& provenance) {
  const Schema<SisoLaws<N>>& schema = schema_of<N>(table);
  const toml::table* law_table = doc[table].as_table();
  if (law_table == nullptr) {
    throw ConfigError(source + ": missing table [" + table + "] (the law's keys: `" + table + ".<key> = ...`)");
  }
  // Only the law's table and [controller]'s two shared keys are this law's; the rest of a
  // controller file belongs to the process.
  toml::table own;
  own.insert(table, *law_table);
  if (const toml::table* controller = doc["controller"].as_table()) {
    toml::table shared;
    for (const char* key : {"u_max_v", "g_min"}) {
      if (const toml::node* node = controller->get(key)) shared.insert(key, *node);
    }
    own.insert("controller", std::move(shared));
  }
  schema.reject_unknown(own, source);  // the copy keeps its keys' places, not its values'
  schema.read(doc, source, laws, provenance, Origin::kFile, [](const Key<SisoLaws<N>>&, const toml::node&) {});
}

}  // namespace

template <int N>
std::string siso_law_effective_toml(const std::string& table, const toml::table& doc, const std::string& source) {
  SisoLaws<N> laws;
  std::vector<Provenance> provenance;
  read_law<N>(table, doc, source, laws, provenance);
  return schema_of<N>(table).effective_toml(laws, provenance, false);
}

template <int N>
std::unique_ptr<ControlLaw<N>> make_siso_law(const std::string& table, const toml::table& doc,
                                             const std::string& source, const SisoLawOptions& options) {
  SisoLaws<N> laws;
  std::vector<Provenance> provenance;
  read_law<N>(table, doc, source, laws, provenance);
  laws.smc.common = laws.smc_boundary.smc.common = laws.super_twisting.common = laws.amsmc_paper.common =
      laws.amsmc.common = laws.backstepping.common = laws.common;
  laws.amsmc_paper.projection = options.projection;
  try {
    if (table == "smc") return std::make_unique<ClassicSmc<N>>(laws.smc);
    if (table == "smc_boundary") return std::make_unique<BoundaryLayerSmc<N>>(laws.smc_boundary);
    if (table == "super_twisting") return std::make_unique<SuperTwistingSmc<N>>(laws.super_twisting);
    if (table == "amsmc_paper") return std::make_unique<PaperAmsmc<N>>(laws.amsmc_paper);
    if (table == "amsmc") return std::make_unique<AdaptiveMovingSmc<N>>(laws.amsmc);
    return std::make_unique<Backstepping<N>>(laws.backstepping);
  } catch (const std::invalid_argument& e) {
    const Schema<SisoLaws<N>>& schema = schema_of<N>(table);
    const std::string message = with_file_keys(e.what(), {{table + "."}, common_law_aliases()},
                                               [&](const std::string& key) { return schema.index(key) >= 0; });
    throw ConfigError(where(doc, source, message) + message);
  }
}

template <int N>
std::vector<std::vector<std::string>> siso_law_keys(const std::string& table) {
  std::vector<std::vector<std::string>> rows;
  const Schema<SisoLaws<N>>& schema = schema_of<N>(table);
  const SisoLaws<N> defaults;
  for (const Key<SisoLaws<N>>& k : schema.keys()) {
    std::string valid = k.kind == KeyKind::kChoice ? Schema<SisoLaws<N>>::choice_text(k) : k.range.describe();
    rows.push_back({k.name, k.unit, valid, k.description, k.required ? "required" : schema.value_text(k, defaults)});
  }
  return rows;
}

template std::unique_ptr<ControlLaw<1>> make_siso_law<1>(const std::string&, const toml::table&, const std::string&,
                                                         const SisoLawOptions&);
template std::unique_ptr<ControlLaw<2>> make_siso_law<2>(const std::string&, const toml::table&, const std::string&,
                                                         const SisoLawOptions&);
template std::unique_ptr<ControlLaw<3>> make_siso_law<3>(const std::string&, const toml::table&, const std::string&,
                                                         const SisoLawOptions&);
template std::unique_ptr<ControlLaw<4>> make_siso_law<4>(const std::string&, const toml::table&, const std::string&,
                                                         const SisoLawOptions&);
template std::string siso_law_effective_toml<1>(const std::string&, const toml::table&, const std::string&);
template std::string siso_law_effective_toml<2>(const std::string&, const toml::table&, const std::string&);
template std::string siso_law_effective_toml<3>(const std::string&, const toml::table&, const std::string&);
template std::string siso_law_effective_toml<4>(const std::string&, const toml::table&, const std::string&);
template std::vector<std::vector<std::string>> siso_law_keys<1>(const std::string&);
template std::vector<std::vector<std::string>> siso_law_keys<2>(const std::string&);
template std::vector<std::vector<std::string>> siso_law_keys<3>(const std::string&);
template std::vector<std::vector<std::string>> siso_law_keys<4>(const std::string&);

}  // namespace amsmc
