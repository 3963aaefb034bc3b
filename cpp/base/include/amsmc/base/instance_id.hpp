#pragma once
// A controller instance's identity in the contract (command_t and status_t
// instance_id): 64 random bits drawn once when the instance starts, never 0,
// since 0 means "none" or "did not decode". The process and every bound loop
// (amsmc_loop) are instances of their own.

#include <cstdint>
#include <random>

namespace amsmc {

inline int64_t draw_instance_id() {
  std::random_device device;
  for (;;) {
    const uint64_t id = (static_cast<uint64_t>(device()) << 32) ^ static_cast<uint64_t>(device());
    if (id != 0) return static_cast<int64_t>(id);
  }
}

}  // namespace amsmc
