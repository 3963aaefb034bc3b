#pragma once
// Reading a program's configuration file from its command line, shared by
// amsmc-controller and amsmc-hwio: --help, --print-schema, --config or
// --check-config FILE, and the options that override the file's keys.

#include <algorithm>
#include <cstdlib>
#include <iostream>
#include <string>
#include <vector>

#include "amsmc/settings/schema.hpp"
#include "command_line.hpp"

namespace amsmc {

/// An --option that sets a key of the program's file (the command line wins over the file).
struct KeyOption {
  const char* option;
  const char* key;
};

/// What a program with a configuration file needs to read its command line.
template <class Root>
struct ConfigProgram {
  const Schema<Root>& schema;
  const char* schema_preamble;         ///< the reference page's text above the tables
  std::vector<KeyOption> key_options;  ///< besides --no-mlock and --require-rt
  Root (*load)(const std::string& path);
  void (*finish)(Root& config, const std::string& source);
  std::string (*listing)(const Root& config);  ///< what --check-config prints under its header
};

/// --help and --print-schema FORMAT print and exit 0. --config FILE (or --check-config
/// FILE) is loaded; each key option sets its key, checked as the file's value would be;
/// `other(option, value)` takes every other option and returns false for an unknown one
/// (`value()` takes the option's value). The whole is then checked again across keys. A
/// bad file or value prints the message and exits 2; --check-config prints every key's
/// effective value and where it came from, and exits 0.
template <class Root, class Other>
Root parse_config_command_line(const CommandLine& cli, const ConfigProgram<Root>& program, int argc, char** argv,
                               Other other) {
  const std::vector<std::string> args(argv + 1, argv + argc);
  std::string path;
  bool check_only = false;
  for (std::size_t i = 0; i < args.size(); ++i) {
    if (args[i] == "--help" || args[i] == "-h") {
      std::cout << cli.usage();
      std::exit(0);
    }
    if (args[i] == "--print-schema") {
      const std::string format = i + 1 < args.size() ? args[i + 1] : "";
      if (format == "markdown") std::cout << program.schema.markdown(program.schema_preamble);
      else if (format == "json") std::cout << program.schema.json();
      else cli.fail("--print-schema needs markdown or json, got \"" + format + "\"");
      std::exit(0);
    }
    if ((args[i] == "--config" || args[i] == "--check-config") && i + 1 < args.size()) {
      if (!path.empty()) cli.fail("give one of --config FILE and --check-config FILE, once");
      path = args[i + 1];
      check_only = args[i] == "--check-config";
    }
  }
  if (path.empty()) cli.fail("--config FILE (or --check-config FILE) is required");
  Root config{};
  try {
    config = program.load(path);
    for (std::size_t i = 0; i < args.size(); ++i) {
      const std::string& a = args[i];
      auto value = [&]() -> std::string {
        if (i + 1 >= args.size()) cli.fail(a + " needs a value");
        return args[++i];
      };
      const auto option = std::find_if(program.key_options.begin(), program.key_options.end(),
                                       [&](const KeyOption& o) { return a == o.option; });
      if (a == "--config" || a == "--check-config") (void)value();
      else if (option != program.key_options.end()) override_setting(config, option->key, value(), "command line (" + a + ")");
      else if (a == "--no-mlock") override_setting(config, "realtime.mlock", "false");
      else if (a == "--require-rt") override_setting(config, "realtime.require", "true");
      else if (!other(a, value)) cli.fail("unknown option " + a);
    }
    program.finish(config, path);
  } catch (const std::exception& e) {
    std::cerr << cli.program() << ": " << e.what() << "\n";
    std::exit(2);
  }
  if (check_only) {
    std::cout << "# " << cli.program() << " --check-config " << path << ": valid\n# every key of the "
              << program.schema.file() << ", its effective value and where the value came from\n"
              << program.listing(config);
    std::exit(0);
  }
  return config;
}

}  // namespace amsmc
