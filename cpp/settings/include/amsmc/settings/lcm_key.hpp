#pragma once
// The shared key that signs LCM messages: where it is required, and reading its
// file. The MAC itself is the LCM bridge's (amsmc/bridge/message_auth.hpp).

#include <array>
#include <cstdint>
#include <string>

#include "amsmc/settings/process_settings.hpp"

namespace amsmc {

/// A key: 32 bytes, written as 64 hex digits (and a newline) in a file of mode 0600.
using LcmKey = std::array<uint8_t, 32>;

/// True when traffic on `url` (a URL check_lcm_url accepts) can leave this host:
/// udpm with ttl > 0. udpm without ttl (LCM's default 0), memq:// and file:// stay.
bool lcm_url_leaves_host(const std::string& url);

/// The key in `path`; throws ConfigError naming the file: missing or unreadable,
/// a mode other than 0600 or 0400 (group or others may read or write it), or
/// contents other than 64 hex digits.
LcmKey read_lcm_key(const std::string& path);

/// What is wrong with the settings' signing, "" if nothing: no key on a URL that
/// leaves this host (with the keygen hint), or a key file read_lcm_key refuses.
std::string lcm_key_problem(const LcmSettings& lcm);

}  // namespace amsmc
