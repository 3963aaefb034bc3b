#include "amsmc/config/parameter_keys.hpp"

#include <cctype>

namespace amsmc {
namespace {

bool word_char(char c) { return std::isalnum(static_cast<unsigned char>(c)) || c == '_' || c == '.'; }

}  // namespace

std::string with_file_keys(const std::string& message, const ParameterKeys& keys,
                           const std::function<bool(const std::string&)>& is_key) {
  std::string out;
  out.reserve(message.size() + 32);
  std::size_t i = 0;
  while (i < message.size()) {
    if (!word_char(message[i])) {
      out += message[i++];
      continue;
    }
    std::size_t end = i;
    while (end < message.size() && word_char(message[end])) ++end;
    std::size_t word_end = end;
    while (word_end > i && message[word_end - 1] == '.') --word_end;  // a full stop ends a sentence
    const std::string word = message.substr(i, word_end - i);
    std::string key;
    if (std::isalpha(static_cast<unsigned char>(word[0])) || word[0] == '_') {
      for (const auto& [name, alias] : keys.aliases) {
        if (word == name) key = alias;
      }
      for (std::size_t p = 0; key.empty() && p < keys.prefixes.size(); ++p) {
        if (is_key(keys.prefixes[p] + word)) key = keys.prefixes[p] + word;
      }
    }
    out += key.empty() ? word : key;
    out.append(message, word_end, end - word_end);
    i = end;
  }
  return out;
}

const std::vector<std::pair<std::string, std::string>>& common_law_aliases() {
  static const std::vector<std::pair<std::string, std::string>> aliases = {{"u_max", "controller.u_max_v"},
                                                                           {"g_min", "controller.g_min"}};
  return aliases;
}

}  // namespace amsmc
