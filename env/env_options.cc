#include "absl/strings/string_view.h"
#include "env/env_options.h"

#include <fstream>
#include <sstream>

#include "absl/strings/str_cat.h"
#include "yaml-cpp/yaml.h"

namespace viper::env {

absl::string_view DataVersionName(DataVersion v) { return v == DataVersion::k2_1_1 ? "2.1.1" : "2.1.3"; }

absl::StatusOr<DataVersion> ParseDataVersion(absl::string_view s) {
  if (s == "2.1.1") return DataVersion::k2_1_1;
  if (s == "2.1.3") return DataVersion::k2_1_3;
  return absl::InvalidArgumentError(absl::StrCat("unknown ALFWorld data version '", s, "' (expected 2.1.1 or 2.1.3)"));
}

absl::string_view EnvBackendName(EnvBackend b) {
  return b == EnvBackend::kBuiltin ? "builtin" : "alfworld";
}

absl::StatusOr<EnvBackend> ParseEnvBackend(absl::string_view s) {
  if (s == "builtin") return EnvBackend::kBuiltin;
  if (s == "alfworld") return EnvBackend::kAlfworld;
  return absl::InvalidArgumentError(
      absl::StrCat("unknown env backend '", s, "' (expected builtin or alfworld)"));
}

absl::Status EnvSource::Validate() const {
  if (backend == EnvBackend::kAlfworld && address.empty() && data.empty()) {
    return absl::InvalidArgumentError(
        "the alfworld backend needs data (the ALFWorld data folder) or address (a running "
        "`viper env serve --backend alfworld`)");
  }
  if (backend == EnvBackend::kBuiltin && !data.empty() && !address.empty()) {
    return absl::InvalidArgumentError(
        "data and address exclude each other on the builtin backend (data: real game files played "
        "in this process; address: a running EnvService)");
  }
  return absl::OkStatus();
}

absl::Status EnvOptions::Validate() const {
  if (episode_cap < 1 || episode_cap > 1000) {
    return absl::InvalidArgumentError(absl::StrCat("episode_cap must be in 1..1000, got ", episode_cap));
  }
  if (image_size < 32 || image_size > 2048) {
    return absl::InvalidArgumentError(absl::StrCat("image_size must be in 32..2048, got ", image_size));
  }
  return absl::OkStatus();
}

absl::StatusOr<EnvOptions> ParseEnvOptions(absl::string_view yaml_text, absl::string_view source,
                                           EnvOptions options) {
  YAML::Node root;
  try {
    root = YAML::Load(std::string(yaml_text));
  } catch (const YAML::Exception& e) {
    return absl::InvalidArgumentError(absl::StrCat(source, ": invalid YAML: ", e.what()));
  }
  if (!root || root.IsNull()) return options;
  if (!root.IsMap()) return absl::InvalidArgumentError(absl::StrCat(source, ": top level must be a mapping"));
  absl::StatusOr<TlsOptions> tls = ParseTlsSection(root, source);
  if (!tls.ok()) return tls.status();
  options.source.tls = *std::move(tls);
  const YAML::Node env = root["env"];
  if (!env) return options;
  if (!env.IsMap()) return absl::InvalidArgumentError(absl::StrCat(source, ": 'env' must be a mapping"));
  for (const auto& kv : env) {
    const std::string key = kv.first.as<std::string>();
    const YAML::Node& v = kv.second;
    auto bad = [&](const char* what) {
      return absl::InvalidArgumentError(absl::StrCat(source, ": env.", key, " must be ", what));
    };
    try {
      if (key == "episode_cap") {
        options.episode_cap = v.as<int>();
      } else if (key == "image_size") {
        options.image_size = v.as<int>();
      } else if (key == "data_version") {
        auto dv = ParseDataVersion(v.as<std::string>());
        if (!dv.ok()) return absl::InvalidArgumentError(absl::StrCat(source, ": env.data_version: ", dv.status().message()));
        options.data_version = *dv;
      } else if (key == "seed") {
        const std::string text = v.as<std::string>();
        if (text.empty() || text[0] == '-') return bad("a non-negative integer");
        options.seed = v.as<uint64_t>();
      } else if (key == "render") {
        options.render = v.as<bool>();
      } else if (key == "backend") {
        auto b = ParseEnvBackend(v.as<std::string>());
        if (!b.ok()) return absl::InvalidArgumentError(absl::StrCat(source, ": env.backend: ", b.status().message()));
        options.source.backend = *b;
      } else if (key == "data") {
        options.source.data = v.as<std::string>();
      } else if (key == "address") {
        options.source.address = v.as<std::string>();
      } else if (key == "auth_token_file") {
        options.source.auth_token_file = v.as<std::string>();
      } else {
        return absl::InvalidArgumentError(absl::StrCat(
            source, ": unknown key env.", key, " (known: episode_cap, image_size, data_version, seed, render, backend, data, address, auth_token_file)"));
      }
    } catch (const YAML::Exception&) {
      if (key == "render") return bad("true or false");
      if (key == "data_version" || key == "backend" || key == "data" || key == "address" ||
          key == "auth_token_file") {
        return bad("a string");
      }
      return bad("an integer");
    }
  }
  if (absl::Status s = options.Validate(); !s.ok()) {
    return absl::InvalidArgumentError(absl::StrCat(source, ": ", s.message()));
  }
  if (absl::Status s = options.source.Validate(); !s.ok()) {
    return absl::InvalidArgumentError(absl::StrCat(source, ": env: ", s.message()));
  }
  return options;
}

absl::StatusOr<EnvOptions> LoadEnvOptions(const std::string& yaml_path, EnvOptions defaults) {
  std::ifstream in(yaml_path);
  if (!in) return absl::NotFoundError(absl::StrCat("cannot open config file ", yaml_path));
  std::stringstream ss;
  ss << in.rdbuf();
  return ParseEnvOptions(ss.str(), yaml_path, defaults);
}

}  // namespace viper::env
