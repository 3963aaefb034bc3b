#pragma once
// Parsing a TOML file or text; a syntax error becomes a ConfigError with the
// file, the line and the column. Reading keys out of the parsed table is the
// schema's (amsmc/settings/schema.hpp).

#include <sstream>
#include <string>

#include <toml++/toml.h>

#include "amsmc/settings/config_error.hpp"

namespace amsmc {

/// Parses `path`; a syntax error becomes a ConfigError with line and column.
inline toml::table parse_toml_file(const std::string& path) {
  try {
    return toml::parse_file(path);
  } catch (const toml::parse_error& e) {
    std::ostringstream out;
    out << path << ":" << e.source().begin.line << ":" << e.source().begin.column << ": " << e.description();
    throw ConfigError(out.str());
  }
}

/// Parses TOML `text`; `source` names it in errors (a file name, or e.g. "<text>").
inline toml::table parse_toml_text(const std::string& text, const std::string& source) {
  try {
    return toml::parse(text, source);
  } catch (const toml::parse_error& e) {
    std::ostringstream out;
    out << source << ":" << e.source().begin.line << ":" << e.source().begin.column << ": " << e.description();
    throw ConfigError(out.str());
  }
}

}  // namespace amsmc
