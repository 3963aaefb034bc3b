#pragma once
// One declared schema per configuration file: every key once, with its type,
// unit, default (or required), valid range or choices, whether it may change
// while the controller runs, a one-line description, and the cross-key
// conditions it takes part in (checked in code, named here). Loading,
// validation, the effective configuration's text, --check-config, the
// reference page (docs/reference/) and the bindings' schema all come from it.
//
// Why a C++ table of key descriptors with member accessors, and not a
// declarative file with a generator (as ros2's generate_parameter_library):
// the table sits next to the structs it fills, the compiler checks each
// accessor against the member's type, nothing is generated into the build,
// and the page and the bindings read the same table the loader reads. A
// generator would add a second language and a build step for the same
// information.
//
// The table of a file is a Schema<Root>, Root the struct the file fills
// (ProcessConfig for the controller, HwioConfig for the driver); a
// default-constructed Root holds every default, so defaults are written once,
// in the struct. Every error is a ConfigError naming the file, the line and
// column, the key and the value; an unknown key or table is refused too, with
// the nearest valid name.

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <optional>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include <toml++/toml.h>

#include "amsmc/base/format_value.hpp"
#include "amsmc/settings/config_error.hpp"
#include "amsmc/settings/provenance.hpp"

namespace amsmc {

enum class KeyKind { kNumber, kInteger, kBoolean, kString, kChoice, kNumbers };

/// What a key's values may be; NaN is never inside. An infinite bound is
/// excluded unless closed (hi = inf with hi_open = false admits +inf).
struct Range {
  double lo = -std::numeric_limits<double>::infinity();
  double hi = std::numeric_limits<double>::infinity();
  bool lo_open = true;
  bool hi_open = true;

  [[nodiscard]] bool contains(double v) const {
    if (std::isnan(v)) return false;
    const bool above = lo_open ? v > lo : v >= lo;
    const bool below = hi_open ? v < hi : v <= hi;
    return above && below;
  }
  /// "finite", "> 0", ">= 0", "in [0, 99]", "in (0, 1)", ...
  [[nodiscard]] std::string describe() const;
};

inline Range finite() { return {}; }
inline Range positive() { return {0.0, std::numeric_limits<double>::infinity(), true, true}; }
inline Range non_negative() { return {0.0, std::numeric_limits<double>::infinity(), false, true}; }
inline Range at_least(double lo) { return {lo, std::numeric_limits<double>::infinity(), false, true}; }
inline Range above(double lo) { return {lo, std::numeric_limits<double>::infinity(), true, true}; }
inline Range closed(double lo, double hi) { return {lo, hi, false, false}; }
inline Range open_closed(double lo, double hi) { return {lo, hi, true, false}; }
inline Range open(double lo, double hi) { return {lo, hi, true, true}; }

/// Whether a key may change while the controller runs (a live change), or only with a restart.
enum class Change { kRestart, kLive };

template <class Root>
struct Key {
  const char* name = "";  ///< dotted: "estimator.pressure_filter_tau_s"
  KeyKind kind = KeyKind::kNumber;
  int count = 1;          ///< kNumbers: the array's length
  const char* unit = "";
  const char* description = "";
  Range range{};          ///< kNumber, kInteger, kNumbers (each element)
  std::vector<const char*> choices;  ///< kChoice
  /// kString: "" when the text is valid, else what it must be ("a udpm://, ... URL").
  std::string (*check_text)(const std::string&) = nullptr;
  bool required = false;
  bool may_be_absent = false;  ///< optional with no default: absent keys are left out of the effective text
  Change change = Change::kRestart;
  const char* conditions = "";   ///< the cross-key conditions it takes part in (checked in code)
  const char* default_from = nullptr;  ///< absent: the value of this key (same kind and count)

  double* (*number)(Root&, int) = nullptr;  ///< kNumber (index 0) and kNumbers
  int* (*integer)(Root&) = nullptr;
  bool* (*boolean)(Root&) = nullptr;
  std::string* (*text)(Root&) = nullptr;
  int (*get_choice)(const Root&) = nullptr;  ///< index into choices
  void (*set_choice)(Root&, int) = nullptr;

  Key& live() {
    change = Change::kLive;
    return *this;
  }
  Key& needed() {
    required = true;
    return *this;
  }
  Key& absent_ok() {
    may_be_absent = true;
    return *this;
  }
  Key& checked_with(const char* what) {
    conditions = what;
    return *this;
  }
  Key& defaults_to(const char* other) {
    default_from = other;
    return *this;
  }
  Key& text_check(std::string (*check)(const std::string&)) {
    check_text = check;
    return *this;
  }
};

// Builders, one per kind (the accessor gives the member the key fills).
template <class Root>
Key<Root> number_key(const char* name, const char* unit, Range range, const char* description,
                     double* (*at)(Root&, int)) {
  Key<Root> k;
  k.name = name, k.kind = KeyKind::kNumber, k.unit = unit, k.range = range, k.description = description, k.number = at;
  return k;
}
template <class Root>
Key<Root> numbers_key(const char* name, int count, const char* unit, Range range, const char* description,
                      double* (*at)(Root&, int)) {
  Key<Root> k = number_key<Root>(name, unit, range, description, at);
  k.kind = KeyKind::kNumbers, k.count = count;
  return k;
}
template <class Root>
Key<Root> integer_key(const char* name, const char* unit, Range range, const char* description, int* (*at)(Root&)) {
  Key<Root> k;
  k.name = name, k.kind = KeyKind::kInteger, k.unit = unit, k.range = range, k.description = description,
  k.integer = at;
  return k;
}
template <class Root>
Key<Root> boolean_key(const char* name, const char* description, bool* (*at)(Root&)) {
  Key<Root> k;
  k.name = name, k.kind = KeyKind::kBoolean, k.description = description, k.boolean = at;
  return k;
}
template <class Root>
Key<Root> string_key(const char* name, const char* description, std::string* (*at)(Root&)) {
  Key<Root> k;
  k.name = name, k.kind = KeyKind::kString, k.description = description, k.text = at;
  return k;
}
template <class Root>
Key<Root> choice_key(const char* name, std::vector<const char*> choices, const char* description,
                     int (*get)(const Root&), void (*set)(Root&, int)) {
  Key<Root> k;
  k.name = name, k.kind = KeyKind::kChoice, k.choices = std::move(choices), k.description = description;
  k.get_choice = get, k.set_choice = set;
  return k;
}

// -- helpers shared by every schema (schema.cpp) -----------------------------------------

/// The shortest decimal that reads back to `v`, written as a TOML float ("10.0", "1e-06", "inf", "nan").
std::string toml_float(double v);
/// `s` as a TOML basic string, quotes included.
std::string toml_string(const std::string& s);
/// A node's value as the file wrote it (for "got ..." in messages).
std::string describe_node(const toml::node& node);
/// "<source>:<line>:<column>: " of a region (the source alone when it has no line).
std::string located(const std::string& source, const toml::source_region& where);
/// The edit distance between two names (for "did you mean").
int edit_distance(std::string_view a, std::string_view b);
/// The candidate nearest `name`, or "" when none is near enough to suggest.
std::string nearest(std::string_view name, const std::vector<std::string>& candidates);
/// SHA-256 of `text` as 64 lowercase hex digits (OpenSSL's libcrypto).
std::string sha256_hex(std::string_view text);
/// lcm.url: an LCM provider URL ("" when valid, else what it must be).
std::string check_lcm_url(const std::string& url);
/// lcm.channel_prefix: letters, digits, '_', '-', '.' and '/', at most 64 of them.
std::string check_channel_prefix(const std::string& prefix);
/// modbus.host: a host name or an IPv4 address.
std::string check_host(const std::string& host);

/// The keys of one file and everything that runs off them.
template <class Root>
class Schema {
 public:
  /// `file` names the file in messages and on the reference page ("controller file").
  Schema(std::string file, std::string program, std::vector<Key<Root>> keys)
      : file_(std::move(file)), program_(std::move(program)), keys_(std::move(keys)) {
    for (const Key<Root>& k : keys_) {
      names_.emplace_back(k.name);
      const std::string t = table_of(k.name);
      for (std::string prefix = t; !prefix.empty(); prefix = table_of(prefix)) {
        if (std::find(tables_.begin(), tables_.end(), prefix) == tables_.end()) tables_.push_back(prefix);
      }
    }
  }

  [[nodiscard]] const std::vector<Key<Root>>& keys() const { return keys_; }
  [[nodiscard]] const std::vector<std::string>& names() const { return names_; }
  [[nodiscard]] const std::string& file() const { return file_; }
  [[nodiscard]] const std::string& program() const { return program_; }
  /// Index of the key called `name`, -1 when there is none.
  [[nodiscard]] int index(std::string_view name) const {
    for (std::size_t i = 0; i < names_.size(); ++i) {
      if (names_[i] == name) return static_cast<int>(i);
    }
    return -1;
  }
  [[nodiscard]] bool is_table(std::string_view name) const {
    return std::find(tables_.begin(), tables_.end(), name) != tables_.end();
  }
  /// "a.b" of "a.b.c"; "" of "a".
  static std::string table_of(std::string_view name) {
    const auto dot = name.rfind('.');
    return dot == std::string_view::npos ? std::string() : std::string(name.substr(0, dot));
  }

  /// Refuses every key and table of `doc` the schema does not have (ConfigError at its line,
  /// with the nearest valid name).
  void reject_unknown(const toml::table& doc, const std::string& source) const { walk(doc, "", source); }

  /// Reads every key present in `doc` into `root` (type and range checked), marking each
  /// `origin`; a required key absent from `doc` fails when `origin` is kFile. `gate` (may be
  /// null) is called with each key present first and may refuse it by throwing.
  template <class Gate>
  void read(const toml::table& doc, const std::string& source, Root& root, std::vector<Provenance>& provenance,
            Origin origin, Gate gate) const {
    provenance.resize(keys_.size());
    for (std::size_t i = 0; i < keys_.size(); ++i) {
      const Key<Root>& k = keys_[i];
      const toml::node* node = doc.at_path(k.name).node();
      if (node == nullptr) {
        if (k.required && origin == Origin::kFile) {
          throw ConfigError(source + ": missing key " + k.name + " (" + type_text(k) + ")");
        }
        continue;
      }
      gate(k, *node);
      read_value(k, *node, source, root);
      provenance[i] = {origin, static_cast<int>(node->source().begin.line),
                       static_cast<int>(node->source().begin.column)};
    }
  }

  /// Sets the key `name` from command-line text (`value`), checked as a file's value would be.
  void set_from_text(Root& root, std::vector<Provenance>& provenance, const std::string& name,
                     const std::string& value, const std::string& source) const {
    const int i = index(name);
    if (i < 0) throw ConfigError(source + ": unknown key " + name);
    const Key<Root>& k = keys_[static_cast<std::size_t>(i)];
    std::string literal = value;
    if (k.kind == KeyKind::kString || k.kind == KeyKind::kChoice) literal = toml_string(value);
    toml::table doc;
    try {
      doc = toml::parse("v = " + literal, source);
    } catch (const toml::parse_error&) {
      throw ConfigError(source + ": " + name + " must be " + type_text(k) + ", got \"" + value + "\"");
    }
    read_value(k, *doc.get("v"), source, root, false);
    provenance.resize(keys_.size());
    provenance[static_cast<std::size_t>(i)] = {Origin::kCommandLine, 0, 0};
  }

  /// Keys with a default_from and no value of their own take the other key's value.
  void apply_derived_defaults(Root& root, const std::vector<Provenance>& provenance) const {
    for (std::size_t i = 0; i < keys_.size(); ++i) {
      const Key<Root>& k = keys_[i];
      if (k.default_from == nullptr || provenance[i].origin != Origin::kDefault) continue;
      const Key<Root>& from = keys_[static_cast<std::size_t>(index(k.default_from))];
      for (int j = 0; j < k.count; ++j) *k.number(root, j) = *from.number(root, j);
    }
  }

  /// True when the key has a value to print (a may_be_absent key never given has none).
  [[nodiscard]] bool present(const Key<Root>& k, const Provenance& p) const {
    return !(k.may_be_absent && p.origin == Origin::kDefault);
  }

  /// The TOML of the key's value in `root` ("10.0", "[1.0, 2.0]", "\"amsmc\"", "true").
  [[nodiscard]] std::string value_text(const Key<Root>& k, const Root& root) const {
    Root& r = const_cast<Root&>(root);  // the accessors are written once, for both directions
    switch (k.kind) {
      case KeyKind::kNumber: return toml_float(*k.number(r, 0));
      case KeyKind::kNumbers: {
        std::string out = "[";
        for (int j = 0; j < k.count; ++j) out += (j ? ", " : "") + toml_float(*k.number(r, j));
        return out + "]";
      }
      case KeyKind::kInteger: return std::to_string(*k.integer(r));
      case KeyKind::kBoolean: return *k.boolean(r) ? "true" : "false";
      case KeyKind::kString: return toml_string(*k.text(r));
      case KeyKind::kChoice: return toml_string(k.choices[static_cast<std::size_t>(k.get_choice(root))]);
    }
    return "";
  }

  /// Every key's effective value as TOML, table by table in the schema's order; with
  /// `annotate`, each line says where its value came from. Without, the text is canonical:
  /// the same values give the same text (it is what the configuration's hash is of).
  [[nodiscard]] std::string effective_toml(const Root& root, const std::vector<Provenance>& provenance,
                                           bool annotate) const {
    std::string out, table = "\x01";
    for (std::size_t i = 0; i < keys_.size(); ++i) {
      const Key<Root>& k = keys_[i];
      const Provenance p = i < provenance.size() ? provenance[i] : Provenance{};
      const std::string t = table_of(k.name);
      if (t != table) {
        out += (out.empty() ? "" : "\n") + ("[" + t + "]\n");
        table = t;
      }
      const std::string leaf = std::string(k.name).substr(t.size() + 1);
      if (!present(k, p)) {
        if (annotate) out += "# " + leaf + ": not given (optional, no default)\n";
        continue;
      }
      std::string line = leaf + " = " + value_text(k, root);
      if (annotate) {
        if (line.size() < 46) line.append(46 - line.size(), ' ');
        line += "  # " + origin_text(k, p);
      }
      out += line + "\n";
    }
    return out;
  }

  /// "file, line 12", "default", "default: surface.c", "command line", "live change".
  static std::string origin_text(const Key<Root>& k, const Provenance& p) {
    switch (p.origin) {
      case Origin::kFile: return "file, line " + std::to_string(p.line);
      case Origin::kCommandLine: return "command line";
      case Origin::kLive: return "live change";
      case Origin::kDefault: break;
    }
    return k.default_from != nullptr ? std::string("default: ") + k.default_from : std::string("default");
  }

  /// "a number (s) > 0", "an integer in [0, 99]", "true or false", "\"box\" or \"damped\"", ...
  [[nodiscard]] static std::string type_text(const Key<Root>& k) {
    const std::string unit = *k.unit ? std::string(" (") + k.unit + ")" : std::string();
    switch (k.kind) {
      case KeyKind::kNumber: return "a number" + unit + " " + k.range.describe();
      case KeyKind::kNumbers:
        return "an array of " + std::to_string(k.count) + " numbers" + unit + ", each " + k.range.describe();
      case KeyKind::kInteger: return "an integer" + unit + " " + k.range.describe();
      case KeyKind::kBoolean: return "true or false";
      case KeyKind::kString: return "a string";
      case KeyKind::kChoice: return choice_text(k);
    }
    return "";
  }

  /// The default as the reference page shows it: the value, "required", "= other.key" or "none".
  [[nodiscard]] std::string default_text(const Key<Root>& k, const Root& defaults) const {
    if (k.required) return "required";
    if (k.default_from != nullptr) return std::string("= ") + k.default_from;
    if (k.may_be_absent) return "none";
    return value_text(k, defaults);
  }

  /// What values are valid, as the reference page shows it.
  [[nodiscard]] static std::string valid_text(const Key<Root>& k) {
    switch (k.kind) {
      case KeyKind::kNumber:
      case KeyKind::kInteger: return k.range.describe();
      case KeyKind::kNumbers: return std::to_string(k.count) + " numbers, each " + k.range.describe();
      case KeyKind::kBoolean: return "true, false";
      case KeyKind::kString: return k.check_text != nullptr ? k.check_text("\x01") : "any string";
      case KeyKind::kChoice: return choice_text(k);
    }
    return "";
  }

  static const char* kind_text(KeyKind kind) {
    switch (kind) {
      case KeyKind::kNumber: return "number";
      case KeyKind::kInteger: return "integer";
      case KeyKind::kBoolean: return "boolean";
      case KeyKind::kString: return "string";
      case KeyKind::kChoice: return "string (choice)";
      case KeyKind::kNumbers: return "array";
    }
    return "";
  }

  /// The reference page: `preamble`, then one table per TOML table of the file.
  [[nodiscard]] std::string markdown(const std::string& preamble) const {
    const Root defaults{};
    auto cell = [](std::string text) {
      std::string out;
      for (const char c : text) out += c == '|' ? std::string("\\|") : std::string(1, c);
      return out;
    };
    std::string out = preamble, table = "\x01";
    for (const Key<Root>& k : keys_) {
      const std::string t = table_of(k.name);
      if (t != table) {
        out += "\n## `[" + t + "]`\n\n| key | type | unit | default | valid | live | description |\n"
               "|---|---|---|---|---|---|---|\n";
        table = t;
      }
      std::string description = k.description;
      if (*k.conditions) description += ". Checked with: " + std::string(k.conditions);
      out += "| `" + std::string(k.name).substr(t.size() + 1) + "` | " + kind_text(k.kind) +
             (k.kind == KeyKind::kNumbers ? "[" + std::to_string(k.count) + "]" : "") + " | " + cell(k.unit) +
             " | `" + cell(default_text(k, defaults)) + "` | " + cell(valid_text(k)) + " | " +
             (k.change == Change::kLive ? "yes" : "no") + " | " + cell(description) + " |\n";
    }
    return out;
  }

  /// Every key as a JSON array of objects (for tools).
  [[nodiscard]] std::string json() const {
    const Root defaults{};
    auto quoted = [](const std::string& s) {
      std::string text = toml_string(s);  // TOML basic strings escape as JSON does for what a schema holds
      return text;
    };
    auto bound = [](double v) { return std::isinf(v) ? std::string("null") : toml_float(v); };
    std::string out = "[\n";
    for (std::size_t i = 0; i < keys_.size(); ++i) {
      const Key<Root>& k = keys_[i];
      out += "  {\"name\": " + quoted(k.name) + ", \"type\": " + quoted(kind_text(k.kind)) +
             ", \"count\": " + std::to_string(k.count) + ", \"unit\": " + quoted(k.unit) +
             ", \"required\": " + (k.required ? "true" : "false") + ", \"default\": " +
             quoted(default_text(k, defaults)) + ", \"live\": " + (k.change == Change::kLive ? "true" : "false");
      if (k.kind == KeyKind::kChoice) {
        out += ", \"choices\": [";
        for (std::size_t j = 0; j < k.choices.size(); ++j) out += (j ? ", " : "") + quoted(k.choices[j]);
        out += "]";
      } else if (k.kind == KeyKind::kNumber || k.kind == KeyKind::kInteger || k.kind == KeyKind::kNumbers) {
        out += ", \"low\": " + bound(k.range.lo) + ", \"low_open\": " + (k.range.lo_open ? "true" : "false") +
               ", \"high\": " + bound(k.range.hi) + ", \"high_open\": " + (k.range.hi_open ? "true" : "false");
      }
      out += ", \"valid\": " + quoted(valid_text(k)) + ", \"description\": " + quoted(k.description) +
             ", \"conditions\": " + quoted(k.conditions) + "}" + (i + 1 < keys_.size() ? ",\n" : "\n");
    }
    return out + "]\n";
  }

  static std::string choice_text(const Key<Root>& k) {
    std::string names;
    for (std::size_t i = 0; i < k.choices.size(); ++i) {
      names += (i == 0 ? "" : (i + 1 == k.choices.size() ? " or " : ", ")) + toml_string(k.choices[i]);
    }
    return names;
  }

 private:
  struct Unknown {
    uint32_t line, column;
    std::string message;
  };

  void walk(const toml::table& t, const std::string& prefix, const std::string& source,
            std::vector<Unknown>& found) const {
    for (auto&& [key, node] : t) {
      const std::string path = prefix.empty() ? std::string(key.str()) : prefix + "." + std::string(key.str());
      if (index(path) >= 0) continue;  // a key: its type is checked when it is read
      if (node.is_table() && is_table(path)) {
        walk(*node.as_table(), path, source, found);
        continue;
      }
      std::string message = located(source, key.source());
      std::string suggestion;
      if (node.is_table()) {
        message += "unknown table [" + path + "] in the " + file_;
        suggestion = nearest(path, tables_);
        if (!suggestion.empty()) suggestion = "[" + suggestion + "]";
      } else {
        message += "unknown key " + path + " = " + describe_node(node) + " in the " + file_;
        suggestion = nearest(path, names_);
        if (!suggestion.empty()) suggestion = "`" + suggestion + "`";
      }
      message += suggestion.empty() ? " (`" + program_ + " --print-schema markdown` lists every key)"
                                    : "; did you mean " + suggestion + "?";
      found.push_back({key.source().begin.line, key.source().begin.column, message});
    }
  }

  // toml++ keeps a table's keys sorted: the first unknown in the file is the one on its earliest line.
  void walk(const toml::table& t, const std::string& prefix, const std::string& source) const {
    std::vector<Unknown> found;
    walk(t, prefix, source, found);
    if (found.empty()) return;
    const auto first = std::min_element(found.begin(), found.end(), [](const Unknown& a, const Unknown& b) {
      return a.line != b.line ? a.line < b.line : a.column < b.column;
    });
    throw ConfigError(first->message + (found.size() > 1 ? " (and " + std::to_string(found.size() - 1) +
                                                               " more unknown keys or tables)"
                                                         : std::string()));
  }

  [[noreturn]] static void refuse(const std::string& name, const toml::node& node, const std::string& source,
                                  const std::string& what, bool with_line) {
    throw ConfigError((with_line ? located(source, node.source()) : source + ": ") + name + " must be " + what +
                      ", got " + describe_node(node));
  }

  /// The unit of element `j`: an array's unit lists one per element ("1/s^2, 1/s"; "-": none).
  static std::string element_unit(const Key<Root>& k, int j) {
    const std::string unit = k.unit;
    if (k.kind != KeyKind::kNumbers || unit.find(", ") == std::string::npos) return unit;
    std::size_t start = 0;
    for (int i = 0; i < j; ++i) {
      start = unit.find(", ", start);
      if (start == std::string::npos) return unit;
      start += 2;
    }
    const std::string part = unit.substr(start, unit.find(", ", start) - start);
    return part == "-" ? std::string() : part;
  }

  void check_number(const Key<Root>& k, int j, const std::string& name, const toml::node& node,
                    const std::string& source, double& out, bool with_line) const {
    const std::optional<double> v = node.value<double>();
    const std::string unit = element_unit(k, j);
    if (!v || node.is_boolean()) refuse(name, node, source, unit.empty() ? "a number" : "a number (" + unit + ")", with_line);
    if (!k.range.contains(*v)) refuse(name, node, source, k.range.describe() + (unit.empty() ? "" : " " + unit), with_line);
    out = *v;
  }

  void read_value(const Key<Root>& k, const toml::node& node, const std::string& source, Root& root,
                  bool with_line = true) const {
    switch (k.kind) {
      case KeyKind::kNumber: {
        double v = 0.0;
        check_number(k, 0, k.name, node, source, v, with_line);
        *k.number(root, 0) = v;
        return;
      }
      case KeyKind::kNumbers: {
        const toml::array* a = node.as_array();
        if (a == nullptr || static_cast<int>(a->size()) != k.count) refuse(k.name, node, source, type_text(k), with_line);
        double values[16];
        for (int j = 0; j < k.count; ++j) {
          check_number(k, j, std::string(k.name) + "[" + std::to_string(j) + "]",
                       *a->get(static_cast<std::size_t>(j)), source, values[j], with_line);
        }
        for (int j = 0; j < k.count; ++j) *k.number(root, j) = values[j];
        return;
      }
      case KeyKind::kInteger: {
        const std::optional<int64_t> v = node.value_exact<int64_t>();
        const std::string unit = *k.unit ? std::string(" ") + k.unit : std::string();
        if (!v) refuse(k.name, node, source, "an integer", with_line);
        if (!k.range.contains(static_cast<double>(*v)) || *v > std::numeric_limits<int>::max() ||
            *v < std::numeric_limits<int>::min()) {
          refuse(k.name, node, source, k.range.describe() + unit, with_line);
        }
        *k.integer(root) = static_cast<int>(*v);
        return;
      }
      case KeyKind::kBoolean: {
        const std::optional<bool> v = node.value_exact<bool>();
        if (!v) refuse(k.name, node, source, "true or false", with_line);
        *k.boolean(root) = *v;
        return;
      }
      case KeyKind::kString: {
        const std::optional<std::string> v = node.value_exact<std::string>();
        if (!v) refuse(k.name, node, source, "a string", with_line);
        if (k.check_text != nullptr) {
          const std::string problem = k.check_text(*v);
          if (!problem.empty()) refuse(k.name, node, source, problem, with_line);
        }
        *k.text(root) = *v;
        return;
      }
      case KeyKind::kChoice: {
        const std::optional<std::string> v = node.value_exact<std::string>();
        if (v) {
          for (std::size_t i = 0; i < k.choices.size(); ++i) {
            if (*v == k.choices[i]) {
              k.set_choice(root, static_cast<int>(i));
              return;
            }
          }
        }
        refuse(k.name, node, source, choice_text(k), with_line);
      }
    }
  }

  std::string file_;
  std::string program_;
  std::vector<Key<Root>> keys_;
  std::vector<std::string> names_;
  std::vector<std::string> tables_;
};

}  // namespace amsmc
