#include "amsmc/settings/lcm_key.hpp"

#include <sys/stat.h>

#include <cctype>
#include <cstdio>
#include <fstream>
#include <iterator>

#include "amsmc/settings/config_error.hpp"

namespace amsmc {

namespace {

constexpr const char* kKeygenHint =
    "make a key with `python -m pybench keygen /etc/amsmc/lcm.key` (it writes 32 random bytes, mode 0600), copy "
    "it to every host of the rig, and set lcm.key_file to it";

std::string octal_mode(unsigned mode) {
  char text[8];
  std::snprintf(text, sizeof text, "%04o", mode & 07777U);
  return text;
}

int hex_value(char c) {
  if (c >= '0' && c <= '9') return c - '0';
  if (c >= 'a' && c <= 'f') return c - 'a' + 10;
  if (c >= 'A' && c <= 'F') return c - 'A' + 10;
  return -1;
}

}  // namespace

bool lcm_url_leaves_host(const std::string& url) {
  if (url.rfind("udpm://", 0) != 0) return false;  // memq:// and file:// never leave the process or host
  const std::size_t q = url.find('?');
  if (q == std::string::npos) return false;  // LCM's udpm default is ttl=0
  const std::string options = "&" + url.substr(q + 1);
  const std::size_t at = options.find("&ttl=");
  if (at == std::string::npos) return false;
  std::size_t i = at + 5;
  int ttl = 0;
  while (i < options.size() && std::isdigit(static_cast<unsigned char>(options[i])) != 0) {
    ttl = ttl * 10 + (options[i++] - '0');
    if (ttl > 255) break;
  }
  return ttl > 0;
}

LcmKey read_lcm_key(const std::string& path) {
  struct stat st {};
  if (::stat(path.c_str(), &st) != 0) {
    throw ConfigError("lcm.key_file \"" + path + "\" cannot be read (no such file?): " + kKeygenHint);
  }
  if (!S_ISREG(st.st_mode)) throw ConfigError("lcm.key_file \"" + path + "\" is not a regular file");
  const unsigned mode = static_cast<unsigned>(st.st_mode) & 07777U;
  if ((mode & 077U) != 0) {
    throw ConfigError("lcm.key_file \"" + path + "\" has mode " + octal_mode(mode) +
                      ": group and others may read or write it; a key must be mode 0600 (chmod 600 " + path + ")");
  }
  std::ifstream in(path, std::ios::binary);
  if (!in) throw ConfigError("lcm.key_file \"" + path + "\" cannot be opened for reading");
  std::string text((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  while (!text.empty() && std::isspace(static_cast<unsigned char>(text.back())) != 0) text.pop_back();
  LcmKey key{};
  bool hex = text.size() == 2 * key.size();
  for (std::size_t i = 0; hex && i < key.size(); ++i) {
    const int hi = hex_value(text[2 * i]), lo = hex_value(text[2 * i + 1]);
    hex = hi >= 0 && lo >= 0;
    if (hex) key[i] = static_cast<uint8_t>(hi * 16 + lo);
  }
  if (!hex) {
    throw ConfigError("lcm.key_file \"" + path + "\" must hold 64 hex digits (a 32-byte key), it holds " +
                      std::to_string(text.size()) + " characters that are not: " + kKeygenHint);
  }
  return key;
}

std::string lcm_key_problem(const LcmSettings& lcm) {
  if (lcm.key_file.empty()) {
    if (!lcm_url_leaves_host(lcm.url)) return "";
    return "lcm.url \"" + lcm.url + "\" leaves this host (ttl > 0) and lcm.key_file is not set: off the host every "
           "message must be signed, so this process will not start unsigned; " + kKeygenHint;
  }
  try {
    (void)read_lcm_key(lcm.key_file);
  } catch (const ConfigError& e) {
    return e.what();
  }
  return "";
}

}  // namespace amsmc
