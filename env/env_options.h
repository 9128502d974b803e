// Options of one household environment instance, settable from YAML (`env:` section) and flags.
#pragma once

#include "common/tls_options.h"
#include "absl/strings/string_view.h"
#include <cstdint>
#include <string>
#include <string_view>

#include "absl/status/statusor.h"
#include "env/game.h"

namespace viper::env {

// ALFWorld data versions: 2.1.1 (the paper's) says "put O in/on R", 2.1.3 says "move O to R".
enum class DataVersion { k2_1_1, k2_1_3 };
absl::string_view DataVersionName(DataVersion v);
absl::StatusOr<DataVersion> ParseDataVersion(absl::string_view s);

// Where the environments come from: this process's built-in engine, or an EnvService (a running
// one at `address`, or for the alfworld backend with no address, one started over `data`).
enum class EnvBackend { kBuiltin, kAlfworld };
absl::string_view EnvBackendName(EnvBackend b);  // "builtin", "alfworld"
absl::StatusOr<EnvBackend> ParseEnvBackend(absl::string_view s);

struct EnvSource {
  EnvBackend backend = EnvBackend::kBuiltin;
  std::string address;          // host:port of an EnvService; empty: in-process / started here
  std::string data;             // alfworld: the ALFWorld data folder ($ALFWORLD_DATA)
  std::string auth_token_file;  // bearer token for the service (first line)
  TlsOptions tls;               // the config's top-level tls: section, for a service at `address`

  // builtin + data: real ALFWorld game files played in this process by the built-in engine.
  bool remote() const { return backend != EnvBackend::kBuiltin || !address.empty(); }
  absl::Status Validate() const;
};

struct EnvOptions {
  int episode_cap = 30;          // steps before an episode ends unwon
  int image_size = 300;          // square RGB frames, like ALFWorld's THOR frames
  DataVersion data_version = DataVersion::k2_1_1;
  uint64_t seed = kDefaultGenerationSeed;  // game generation seed
  bool render = true;            // render a frame on reset/step
  EnvSource source;              // keys backend, data, address, auth_token_file

  absl::Status Validate() const;
};

// Reads the `env:` mapping of a YAML config file; unknown keys and bad values are errors that
// name the file and key. Keys: episode_cap, image_size, data_version, seed, render.
absl::StatusOr<EnvOptions> LoadEnvOptions(const std::string& yaml_path, EnvOptions defaults = {});
// Same, from YAML text (for tests); `source` names it in messages.
absl::StatusOr<EnvOptions> ParseEnvOptions(absl::string_view yaml_text, absl::string_view source,
                                           EnvOptions defaults = {});

}  // namespace viper::env
