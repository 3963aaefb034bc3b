#include "amsmc/settings/schema.hpp"

#include <openssl/evp.h>

#include <algorithm>
#include <cctype>
#include <cstdio>
#include <cstdlib>
#include <sstream>

namespace amsmc {
namespace {

std::string bound(double v) { return format_value(v); }

}  // namespace

std::string Range::describe() const {
  const bool no_lo = std::isinf(lo) && lo < 0 && lo_open;
  const bool no_hi = std::isinf(hi) && hi > 0 && hi_open;
  if (no_lo && no_hi) return "finite";
  if (no_hi) return (lo_open ? "> " : ">= ") + bound(lo);
  if (no_lo) return (hi_open ? "< " : "<= ") + bound(hi);
  return std::string("in ") + (lo_open ? "(" : "[") + bound(lo) + ", " + bound(hi) + (hi_open ? ")" : "]");
}

std::string toml_float(double v) {
  if (std::isnan(v)) return "nan";
  if (std::isinf(v)) return v > 0 ? "inf" : "-inf";
  std::string text = bound(v);
  if (text.find_first_of(".en") == std::string::npos) text += ".0";
  return text;
}

std::string toml_string(const std::string& s) {
  std::string out = "\"";
  for (const char c : s) {
    switch (c) {
      case '"': out += "\\\""; break;
      case '\\': out += "\\\\"; break;
      case '\n': out += "\\n"; break;
      case '\t': out += "\\t"; break;
      case '\r': out += "\\r"; break;
      default:
        if (static_cast<unsigned char>(c) < 0x20 || c == 0x7f) {
          char escaped[8];
          std::snprintf(escaped, sizeof escaped, "\\u%04x", static_cast<unsigned>(static_cast<unsigned char>(c)));
          out += escaped;
        } else {
          out += c;
        }
    }
  }
  return out + "\"";
}

std::string describe_node(const toml::node& node) {
  if (const auto s = node.value_exact<std::string>()) return toml_string(*s);
  if (const auto d = node.value_exact<double>()) return toml_float(*d);
  std::ostringstream out;
  node.visit([&out](const auto& value) { out << value; });
  return out.str();
}

std::string located(const std::string& source, const toml::source_region& where) {
  if (where.begin.line == 0) return source + ": ";
  return source + ":" + std::to_string(where.begin.line) + ":" + std::to_string(where.begin.column) + ": ";
}

int edit_distance(std::string_view a, std::string_view b) {
  std::vector<int> row(b.size() + 1);
  for (std::size_t j = 0; j <= b.size(); ++j) row[j] = static_cast<int>(j);
  for (std::size_t i = 1; i <= a.size(); ++i) {
    int diagonal = row[0];
    row[0] = static_cast<int>(i);
    for (std::size_t j = 1; j <= b.size(); ++j) {
      const int up = row[j];
      row[j] = std::min({row[j] + 1, row[j - 1] + 1, diagonal + (a[i - 1] == b[j - 1] ? 0 : 1)});
      diagonal = up;
    }
  }
  return row[b.size()];
}

std::string nearest(std::string_view name, const std::vector<std::string>& candidates) {
  std::string best;
  int best_distance = 0;
  for (const std::string& c : candidates) {
    const int d = edit_distance(name, c);
    if (best.empty() || d < best_distance) {
      best = c;
      best_distance = d;
    }
  }
  // Near enough to be a slip: a few edits, and under a third of the name.
  const int allowed = std::max(2, static_cast<int>(best.size()) / 3);
  return !best.empty() && best_distance <= allowed ? best : std::string();
}

std::string sha256_hex(std::string_view text) {
  unsigned char digest[EVP_MAX_MD_SIZE];
  unsigned int length = 0;
  if (EVP_Digest(text.data(), text.size(), digest, &length, EVP_sha256(), nullptr) != 1 || length != 32) {
    throw ConfigError("SHA-256 failed (OpenSSL EVP_Digest)");
  }
  static const char* hex = "0123456789abcdef";
  std::string out(64, '0');
  for (unsigned int i = 0; i < 32; ++i) {
    out[2 * i] = hex[digest[i] >> 4];
    out[2 * i + 1] = hex[digest[i] & 0x0f];
  }
  return out;
}

namespace {

bool all_digits(std::string_view s) {
  return !s.empty() && std::all_of(s.begin(), s.end(), [](unsigned char c) { return std::isdigit(c) != 0; });
}

/// "a.b.c.d" with each part 0..255; `first` gets the first part.
bool ipv4(std::string_view s, int& first) {
  int parts = 0;
  std::size_t start = 0;
  while (true) {
    const std::size_t dot = s.find('.', start);
    const std::string_view part = s.substr(start, dot == std::string_view::npos ? std::string_view::npos : dot - start);
    if (!all_digits(part) || part.size() > 3 || std::stoi(std::string(part)) > 255) return false;
    if (parts == 0) first = std::stoi(std::string(part));
    ++parts;
    if (dot == std::string_view::npos) break;
    start = dot + 1;
  }
  return parts == 4;
}

bool port(std::string_view s) { return all_digits(s) && s.size() <= 5 && std::stoi(std::string(s)) >= 1 && std::stoi(std::string(s)) <= 65535; }

}  // namespace

std::string check_lcm_url(const std::string& url) {
  static const std::string what =
      "an LCM URL: udpm://GROUP:PORT (a multicast IPv4 group 224-239.x.x.x) with optional ?ttl=N"
      "&recv_buf_size=N, or memq://, or file://PATH?mode=r|w";
  const std::size_t scheme_end = url.find("://");
  if (scheme_end == std::string::npos) return what;
  const std::string scheme = url.substr(0, scheme_end);
  std::string rest = url.substr(scheme_end + 3);
  std::string options;
  if (const std::size_t q = rest.find('?'); q != std::string::npos) {
    options = rest.substr(q + 1);
    rest = rest.substr(0, q);
  }
  if (scheme == "memq") return rest.empty() && options.empty() ? "" : what;
  if (scheme == "file") return rest.empty() ? what : "";
  if (scheme != "udpm") return what;
  const std::size_t colon = rest.rfind(':');
  int first = 0;
  if (colon == std::string::npos || !ipv4(rest.substr(0, colon), first) || first < 224 || first > 239 ||
      !port(rest.substr(colon + 1))) {
    return what;
  }
  std::size_t start = 0;
  while (!options.empty() && start <= options.size()) {
    const std::size_t amp = options.find('&', start);
    const std::string option = options.substr(start, amp == std::string::npos ? std::string::npos : amp - start);
    const std::size_t eq = option.find('=');
    const std::string name = option.substr(0, eq);
    const std::string value = eq == std::string::npos ? "" : option.substr(eq + 1);
    if ((name != "ttl" && name != "recv_buf_size") || !all_digits(value)) return what;
    if (name == "ttl" && std::stoi(value) > 255) return what;
    if (amp == std::string::npos) break;
    start = amp + 1;
  }
  return "";
}

std::string check_channel_prefix(const std::string& prefix) {
  const bool ok = prefix.size() <= 64 && std::all_of(prefix.begin(), prefix.end(), [](unsigned char c) {
                    return std::isalnum(c) != 0 || c == '_' || c == '-' || c == '.' || c == '/';
                  });
  return ok ? "" : "at most 64 letters, digits, '_', '-', '.' or '/' (prepended to the channel names)";
}

std::string check_host(const std::string& host) {
  int first = 0;
  if (ipv4(host, first)) return "";
  // A DNS name: labels of letters, digits and '-', separated by dots.
  bool ok = !host.empty() && host.size() <= 253 && host.front() != '.' && host.back() != '.';
  std::size_t label = 0;
  for (const char c : host) {
    if (c == '.') {
      ok = ok && label > 0;
      label = 0;
    } else {
      ok = ok && (std::isalnum(static_cast<unsigned char>(c)) != 0 || c == '-') && ++label <= 63;
    }
  }
  return ok ? "" : "a host name or an IPv4 address";
}

}  // namespace amsmc
