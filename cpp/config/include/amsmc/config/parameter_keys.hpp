#pragma once
// The core names a parameter as its parameter struct does ("c_max[1]",
// "memory_s"); a file names it by its key ("amsmc.c_max[1]",
// "estimator.dead_time_memory_s"). This is the map from the one to the other,
// for the refusals the core throws at construction.

#include <functional>
#include <string>
#include <utility>
#include <vector>

namespace amsmc {

/// How one component's parameter names read as keys of a file: the name `n` is the key
/// of `aliases` when it is there, else `prefix + n` for the first of `prefixes` that
/// makes a key of the file; a word that is neither is no parameter of it.
struct ParameterKeys {
  std::vector<std::string> prefixes;
  std::vector<std::pair<std::string, std::string>> aliases;
};

/// `message` with every parameter name in it written as its key (`is_key`: whether a
/// dotted name is a key of the file). A word is a run of letters, digits, '_' and '.'
/// that starts with a letter or '_'; an index after it ("[1]") stays as it is.
std::string with_file_keys(const std::string& message, const ParameterKeys& keys,
                           const std::function<bool(const std::string&)>& is_key);

/// The settings every law shares, as the controller's and the SISO files name them
/// (CommonLawParameters' u_max and g_min are [controller] u_max_v and g_min).
const std::vector<std::pair<std::string, std::string>>& common_law_aliases();

}  // namespace amsmc
