// Opens the environments an EnvSource names: the in-process built-in engine, a running
// EnvService, or, for the alfworld backend without an address, ALFWorld's engine service started
// as a child process for the caller's lifetime (env/alfworld/alfworld_service.py in the
// engine's venv).
#pragma once

#include <sys/types.h>

#include <memory>
#include <string>

#include "absl/status/statusor.h"
#include "absl/time/time.h"
#include "env/env_observation.h"
#include "env/env_options.h"

namespace viper::env {

// A child process serving EnvService over ALFWorld's engine; stopped (SIGTERM, then SIGKILL)
// when destroyed. The child also gets SIGTERM if this process dies first.
class AlfworldServiceProcess {
 public:
  // Starts the service over `data` and waits (up to `startup_timeout`) for it to listen. Errors
  // carry the service's own message (a missing folder, no engine venv).
  static absl::StatusOr<std::unique_ptr<AlfworldServiceProcess>> Start(
      const std::string& data, const std::string& auth_token_file,
      absl::Duration startup_timeout = absl::Minutes(2));
  ~AlfworldServiceProcess();
  AlfworldServiceProcess(const AlfworldServiceProcess&) = delete;
  AlfworldServiceProcess& operator=(const AlfworldServiceProcess&) = delete;

  const std::string& address() const { return address_; }
  pid_t pid() const { return pid_; }

 private:
  AlfworldServiceProcess() = default;
  pid_t pid_ = -1;
  std::string address_;
  std::string scratch_dir_;
};

// The engine venv's python and the service script: $VIPER_ALFWORLD_PYTHON and
// $VIPER_ALFWORLD_SERVICE, else the source tree's .venv-alfworld and env/alfworld/.
std::string AlfworldPython();
std::string AlfworldServiceScript();

// `max_slots`: slots the caller will use (0..max_slots-1). A remote source is checked with a
// Health call before it is returned.
absl::StatusOr<std::unique_ptr<BatchedEnv>> OpenEnvs(const EnvSource& source, int max_slots,
                                                     const std::string& session_id);

}  // namespace viper::env
