#include "env/service/env_source.h"

#include <signal.h>
#include <sys/prctl.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <vector>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/strip.h"
#include "absl/time/clock.h"
#include "common/file_io.h"
#include "env/alfred/game_library.h"
#include "env/service/env_batch.h"
#include "env/service/real_game_batch.h"
#include "env/service/remote_env.h"

#ifndef VIPER_SOURCE_DIR
#define VIPER_SOURCE_DIR "."
#endif

namespace viper::env {
namespace {

std::string EnvOr(const char* name, const std::string& fallback) {
  const char* v = std::getenv(name);
  return v != nullptr && *v != '\0' ? std::string(v) : fallback;
}

// The child: own process group, stdout onto stderr (the caller's stdout may be --json output),
// and SIGTERM when the parent dies.
[[noreturn]] void ExecService(const std::vector<std::string>& argv) {
  prctl(PR_SET_PDEATHSIG, SIGTERM);
  setpgid(0, 0);
  dup2(2, 1);
  std::vector<char*> args;
  for (const std::string& a : argv) args.push_back(const_cast<char*>(a.c_str()));
  args.push_back(nullptr);
  execv(argv[0].c_str(), args.data());
  _exit(127);
}

// An owning BatchedEnv over a client and, when it started one, the service process.
class OwnedRemoteEnvs final : public BatchedEnv {
 public:
  OwnedRemoteEnvs(std::unique_ptr<AlfworldServiceProcess> process,
                  std::unique_ptr<RemoteEnvClient> client)
      : process_(std::move(process)), client_(std::move(client)) {}
  absl::StatusOr<std::vector<EnvObservation>> Reset(
      const std::vector<EnvResetItem>& items) override {
    return client_->Reset(items);
  }
  absl::StatusOr<std::vector<EnvObservation>> Step(const std::vector<EnvStepItem>& items) override {
    return client_->Step(items);
  }
  absl::StatusOr<std::vector<GameInfo>> ListGames(Split split, uint64_t seed) override {
    return client_->ListGames(split, seed);
  }

 private:
  std::unique_ptr<AlfworldServiceProcess> process_;  // destroyed after the client
  std::unique_ptr<RemoteEnvClient> client_;
};

absl::StatusOr<std::string> ReadToken(const std::string& path) {
  if (path.empty()) return std::string();
  std::ifstream in(path);
  std::string token;
  if (!in || !std::getline(in, token)) {
    return absl::InvalidArgumentError(absl::StrCat("cannot read env auth_token_file ", path));
  }
  token = std::string(absl::StripAsciiWhitespace(token));
  if (token.empty())
    return absl::InvalidArgumentError(absl::StrCat("env auth_token_file ", path, " is empty"));
  return token;
}

}  // namespace

std::string AlfworldPython() {
  return EnvOr("VIPER_ALFWORLD_PYTHON",
               std::string(VIPER_SOURCE_DIR) + "/.venv-alfworld/bin/python");
}

std::string AlfworldServiceScript() {
  return EnvOr("VIPER_ALFWORLD_SERVICE",
               std::string(VIPER_SOURCE_DIR) + "/env/alfworld/alfworld_service.py");
}

absl::StatusOr<std::unique_ptr<AlfworldServiceProcess>> AlfworldServiceProcess::Start(
    const std::string& data, const std::string& auth_token_file, absl::Duration startup_timeout) {
  const std::string python = AlfworldPython();
  if (access(python.c_str(), X_OK) != 0) {
    return absl::FailedPreconditionError(
        absl::StrCat("the ALFWorld engine's python ", python,
                     " is missing: run scripts/install_deps.sh (or set VIPER_ALFWORLD_PYTHON)"));
  }
  std::unique_ptr<AlfworldServiceProcess> p(new AlfworldServiceProcess());
  char scratch[] = "/tmp/viper-alfworld-XXXXXX";
  if (mkdtemp(scratch) == nullptr)
    return absl::InternalError("mkdtemp failed for the service's port file");
  p->scratch_dir_ = scratch;
  const std::string port_file = p->scratch_dir_ + "/port";
  std::vector<std::string> argv = {python,      AlfworldServiceScript(), "--data",      data,
                                   "--address", "127.0.0.1:0",           "--port-file", port_file};
  if (!auth_token_file.empty()) {
    argv.push_back("--auth-token-file");
    argv.push_back(auth_token_file);
  }
  p->pid_ = fork();
  if (p->pid_ < 0) return absl::InternalError("fork failed starting the ALFWorld service");
  if (p->pid_ == 0) ExecService(argv);
  const absl::Time give_up = absl::Now() + startup_timeout;
  while (absl::Now() < give_up) {
    int status = 0;
    if (waitpid(p->pid_, &status, WNOHANG) == p->pid_) {
      p->pid_ = -1;
      return absl::FailedPreconditionError(
          absl::StrCat("the ALFWorld service exited with status ",
                       WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status),
                       " before listening (its message is above)"));
    }
    absl::StatusOr<std::string> text = ReadTextFile(port_file);
    int port = 0;
    if (text.ok() && absl::SimpleAtoi(absl::StripAsciiWhitespace(*text), &port) && port > 0) {
      p->address_ = absl::StrCat("127.0.0.1:", port);
      return p;
    }
    absl::SleepFor(absl::Milliseconds(50));
  }
  return absl::DeadlineExceededError(absl::StrCat("the ALFWorld service did not listen within ",
                                                  absl::FormatDuration(startup_timeout)));
}

AlfworldServiceProcess::~AlfworldServiceProcess() {
  if (pid_ > 0) {
    kill(pid_, SIGTERM);
    const absl::Time give_up = absl::Now() + absl::Seconds(10);
    int status = 0;
    while (waitpid(pid_, &status, WNOHANG) == 0 && absl::Now() < give_up) {
      absl::SleepFor(absl::Milliseconds(20));
    }
    if (absl::Now() >= give_up) {
      kill(pid_, SIGKILL);
      waitpid(pid_, &status, 0);
    }
  }
  if (!scratch_dir_.empty()) {
    std::error_code ec;
    std::filesystem::remove_all(scratch_dir_, ec);
  }
}

absl::StatusOr<std::unique_ptr<BatchedEnv>> OpenEnvs(const EnvSource& source, int max_slots,
                                                     const std::string& session_id) {
  if (absl::Status s = source.Validate(); !s.ok()) return s;
  if (!source.remote()) {
    if (source.data.empty()) {
      return std::make_unique<RealGameBatch>(std::make_shared<GeneratedGames>(),
                                             std::max(1, max_slots));
    }
    absl::StatusOr<std::shared_ptr<alfred::GameLibrary>> library =
        alfred::GameLibrary::Open(source.data);
    if (!library.ok()) return library.status();
    return std::make_unique<RealGameBatch>(std::make_shared<FileGames>(*std::move(library)),
                                           std::max(1, max_slots));
  }
  std::unique_ptr<AlfworldServiceProcess> process;
  std::string address = source.address;
  if (address.empty()) {
    absl::StatusOr<std::unique_ptr<AlfworldServiceProcess>> started =
        AlfworldServiceProcess::Start(source.data, source.auth_token_file);
    if (!started.ok()) return started.status();
    process = *std::move(started);
    address = process->address();
  }
  absl::StatusOr<std::string> token = ReadToken(source.auth_token_file);
  if (!token.ok()) return token.status();
  RemoteEnvOptions ro;
  ro.session_id = session_id;
  ro.auth_token = *token;
  // The real engine re-parses a game's PDDL problem at every new game (~1-2 s each, one lock).
  ro.deadline = absl::Minutes(10);
  // A service this process started listens on loopback in plaintext; one named by env.address
  // is reached with the config's tls: section.
  absl::StatusOr<ChannelSecurity> security =
      process != nullptr ? ChannelSecurity::Plaintext() : ChannelSecurity::Load(source.tls);
  if (!security.ok()) return security.status();
  if (process == nullptr) {
    if (absl::Status s = PreflightTls(address, source.tls); !s.ok()) return s;
    ro.tls_diagnoser = security->DiagnoserFor(address);
  }
  auto client = std::make_unique<RemoteEnvClient>(CreateEnvChannel(address, *security), ro);
  absl::StatusOr<v1::HealthResponse> health = client->Health();
  if (!health.ok()) {
    return absl::Status(health.status().code(),
                        absl::StrCat("EnvService at ", address, ": ", health.status().message()));
  }
  const std::string expected(EnvBackendName(source.backend));
  if (health->backend() != expected) {
    return absl::FailedPreconditionError(absl::StrCat(
        "EnvService at ", address, " plays the ", health->backend(), " backend, not ", expected));
  }
  return std::make_unique<OwnedRemoteEnvs>(std::move(process), std::move(client));
}

}  // namespace viper::env
