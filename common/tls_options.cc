#include "common/tls_options.h"

#include "absl/strings/str_cat.h"
#include "yaml-cpp/yaml.h"

namespace viper {

absl::Status TlsOptions::Validate() const {
  if (cert_file.empty() != key_file.empty()) {
    return absl::InvalidArgumentError("tls.cert_file and tls.key_file go together (one is set, the other is not)");
  }
  if (!enabled() && (!cert_file.empty() || mutual || !server_name.empty())) {
    return absl::InvalidArgumentError(
        "tls.ca_file is empty, so TLS is off, but tls.cert_file, tls.mutual or tls.server_name is set: "
        "name the CA file to turn TLS on");
  }
  if (bind_actor_ids && !mutual) {
    return absl::InvalidArgumentError(
        "tls.bind_actor_ids needs tls.mutual: true (actors are told apart by their client certificates)");
  }
  return absl::OkStatus();
}

absl::StatusOr<TlsOptions> ParseTlsSection(const YAML::Node& root, absl::string_view source) {
  TlsOptions tls;
  if (!root || !root.IsMap()) return tls;
  const YAML::Node section = root["tls"];
  if (!section || section.IsNull()) return tls;
  if (!section.IsMap()) return absl::InvalidArgumentError(absl::StrCat(source, ": tls must be a mapping"));
  for (const auto& kv : section) {
    const std::string key = kv.first.as<std::string>();
    try {
      if (key == "ca_file") {
        tls.ca_file = kv.second.as<std::string>();
      } else if (key == "cert_file") {
        tls.cert_file = kv.second.as<std::string>();
      } else if (key == "key_file") {
        tls.key_file = kv.second.as<std::string>();
      } else if (key == "server_name") {
        tls.server_name = kv.second.as<std::string>();
      } else if (key == "mutual") {
        tls.mutual = kv.second.as<bool>();
      } else if (key == "bind_actor_ids") {
        tls.bind_actor_ids = kv.second.as<bool>();
      } else {
        return absl::InvalidArgumentError(absl::StrCat(source, ": unknown key tls.", key,
                                                       " (known: ca_file, cert_file, key_file, mutual, "
                                                       "server_name, bind_actor_ids)"));
      }
    } catch (const YAML::Exception&) {
      const bool flag = key == "mutual" || key == "bind_actor_ids";
      return absl::InvalidArgumentError(
          absl::StrCat(source, ": tls.", key, " must be ", flag ? "true or false" : "a string"));
    }
  }
  if (absl::Status s = tls.Validate(); !s.ok()) return absl::InvalidArgumentError(absl::StrCat(source, ": ", s.message()));
  return tls;
}

}  // namespace viper
