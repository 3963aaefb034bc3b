#include "amsmc/config/live_config.hpp"

#include "amsmc/settings/schema.hpp"
#include "amsmc/settings/toml_reader.hpp"

namespace amsmc {

LiveConfig::LiveConfig(ProcessConfig config)
    : config_(std::move(config)), text_(effective_text(config_)), sha256_(sha256_hex(text_)) {}

LiveConfig::Proposal LiveConfig::propose(const std::string& assignments, const std::string& source) const {
  Proposal out;
  try {
    const toml::table doc = parse_toml_text(assignments, source);
    const Schema<ProcessConfig>& schema = controller_schema();
    schema.reject_unknown(doc, source);
    if (doc.empty()) throw ConfigError(source + ": no key to set");
    ProcessConfig next = config_;
    for (Provenance& p : next.provenance) {
      if (p.origin == Origin::kLive) p.line = p.column = 0;  // lines of an earlier change's text
    }
    schema.read(doc, source, next, next.provenance, Origin::kLive, [&](const Key<ProcessConfig>& k, const toml::node& node) {
      if (k.change != Change::kLive) {
        throw ConfigError(located(source, node.source()) + k.name +
                          " cannot change while the controller runs: only the laws' gains are live (the model, the "
                          "estimators, the loop, the limits, LCM, real time and the sets AMSMC's estimates are kept "
                          "in take a restart with the new file)");
      }
    });
    finish_process_config(next, source, Origin::kLive);  // every cross-key condition, as at load
    out.law = make_law(next.controller, next.controller.law);
    out.text = effective_text(next);
    out.sha256 = sha256_hex(out.text);
    out.config = std::move(next);
    out.accepted = true;
  } catch (const ConfigError& e) {
    out.reason = e.what();
  }
  return out;
}

void LiveConfig::commit(Proposal&& proposal, const std::string& assignments) {
  config_ = std::move(proposal.config);
  text_ = std::move(proposal.text);
  sha256_ = std::move(proposal.sha256);
  last_change_ = assignments;
  ++accepted_;
}

}  // namespace amsmc
