#pragma once
// Where each effective value of a configuration came from (per key of its schema).

namespace amsmc {

enum class Origin { kDefault, kFile, kCommandLine, kLive };

struct Provenance {
  Origin origin = Origin::kDefault;
  int line = 0;    ///< in the file (or the change's text) when origin is kFile or kLive
  int column = 0;
};

}  // namespace amsmc
