// The process supervisor of `viper cluster`: starts the services of a run as child processes of
// this binary, restarts the ones marked restartable when they exit, follows the main child's log
// for its progress lines, and stops everything in phases (the children that must checkpoint
// first, with a longer grace period). Torch-free; knows nothing of what the children do.
#pragma once

#include <sys/types.h>

#include <atomic>
#include <fstream>
#include <functional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "config/run_config.h"

namespace viper::supervisor {

struct ChildSpec {
  std::string name;               // also the log's name: <log_dir>/<name>.log
  std::vector<std::string> argv;  // argv[0] is ignored by SpawnSelf; "viper" by convention
  bool restart_on_exit = false;   // restarted whenever it exits or is killed
  // Restarted when a signal kills it (SIGKILL, the OOM killer), up to kMaxKilledRestarts times;
  // its own exit, with any code, still ends the run. For learners: they resume from their newest
  // checkpoint, so a killed one is restarted rather than ending a run of weeks.
  bool restart_when_killed = false;
  bool stops_first = false;       // SIGTERM in the first stop phase (learners checkpoint on it)
  int stop_grace_ms = 30000;      // SIGKILL after this long without exiting
};

// The children of one run of `viper cluster`: the captioning service (when perception is
// caption), the learner ranks, then the actors. `token_file` (may be empty) holds the shared
// bearer token for the captioner.
std::vector<ChildSpec> ClusterChildren(const config::RunConfig& config, const std::string& config_path,
                                       const std::string& token_file);

class Supervisor {
 public:
  static constexpr int kMaxKilledRestarts = 10;

  // `main_child` names the child whose exit ends the run and whose log lines starting with one of
  // `progress_prefixes` are printed; `print` receives every line the supervisor prints.
  Supervisor(std::vector<ChildSpec> children, std::string log_dir, std::string main_child,
             std::vector<std::string> progress_prefixes, std::function<void(const std::string&)> print);

  // Starts every child, then supervises until the main child exits (its exit code is returned:
  // 1 when it was killed past its restarts) or `*stop` becomes true (0); then stops all children in phases.
  int Run(const std::atomic<bool>* stop);

 private:
  struct Child {
    ChildSpec spec;
    pid_t pid = -1;
    int restarts = 0;
  };

  std::string LogOf(const std::string& name) const;  // <log_dir>/<name>.log
  void StartAll();
  // Reaps exited children, restarting the restartable ones. True once the main child exited.
  bool ReapChildren(int* main_exit_code);
  void PumpMainLog();
  void StopAll();
  void StopPhase(bool stops_first);

  std::vector<Child> children_;
  std::string log_dir_;
  std::string main_child_;
  std::vector<std::string> progress_prefixes_;
  std::function<void(const std::string&)> print_;
  std::ifstream follow_;
  std::string pending_line_;
};

}  // namespace viper::supervisor
