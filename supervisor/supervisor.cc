#include "supervisor/supervisor.h"

#include <signal.h>
#include <sys/wait.h>

#include <chrono>
#include <thread>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "supervisor/process.h"

namespace viper::supervisor {

std::vector<ChildSpec> ClusterChildren(const config::RunConfig& config, const std::string& config_path,
                                       const std::string& token_file) {
  std::vector<ChildSpec> children;
  if (config.perception == "caption") {
    ChildSpec c{"captioner",
                {"viper", "captioner", "serve", "--model", config.captioner_model, "--port",
                 absl::StrCat(config.captioner_port), "--max-batch", absl::StrCat(config.captioner_max_batch),
                 "--max-wait-ms", absl::StrCat(config.captioner_max_wait_ms), "--address", config.bind_host,
                 "--metrics-address", "", "--device", config.captioner_device}};
    if (!token_file.empty()) c.argv.insert(c.argv.end(), {"--auth-token-file", token_file});
    if (config.tls.enabled()) {
      c.argv.insert(c.argv.end(), {"--tls-ca-file", config.tls.ca_file, "--tls-cert-file", config.tls.cert_file,
                                   "--tls-key-file", config.tls.key_file});
      if (config.tls.mutual) c.argv.push_back("--tls-mutual");
    }
    c.restart_on_exit = true;
    children.push_back(c);
  }
  for (int r = 0; r < config.ranks; ++r) {
    ChildSpec c{absl::StrCat("learner-", r),
                {"viper", "learner", "ppo", "--config", config_path, "--rank", absl::StrCat(r)}};
    c.stops_first = true;
    c.restart_when_killed = true;
    c.stop_grace_ms = 180000;  // a learner finishes its update before it checkpoints
    children.push_back(c);
  }
  for (int i = 0; i < config.actors; ++i) {
    ChildSpec c{absl::StrCat("actor-", i), {"viper", "actor", "--config", config_path, "--index", absl::StrCat(i)}};
    c.restart_on_exit = true;
    children.push_back(c);
  }
  return children;
}

Supervisor::Supervisor(std::vector<ChildSpec> children, std::string log_dir, std::string main_child,
                       std::vector<std::string> progress_prefixes, std::function<void(const std::string&)> print)
    : log_dir_(std::move(log_dir)),
      main_child_(std::move(main_child)),
      progress_prefixes_(std::move(progress_prefixes)),
      print_(std::move(print)) {
  for (auto& spec : children) children_.push_back({std::move(spec)});
}

std::string Supervisor::LogOf(const std::string& name) const { return absl::StrCat(log_dir_, "/", name, ".log"); }

int Supervisor::Run(const std::atomic<bool>* stop) {
  StartAll();
  int exit_code = 0;
  bool main_done = false;
  while (!main_done && !stop->load()) {
    std::this_thread::sleep_for(std::chrono::milliseconds(200));
    PumpMainLog();
    main_done = ReapChildren(&exit_code);
  }
  PumpMainLog();
  if (stop->load()) print_("cluster: stopping (learners checkpoint first)");
  StopAll();
  PumpMainLog();
  return exit_code;
}

void Supervisor::StartAll() {
  for (auto& c : children_) {
    c.pid = SpawnSelf(c.spec.argv, LogOf(c.spec.name));
    print_(absl::StrFormat("cluster: started %s (pid %d), log %s", c.spec.name, c.pid, LogOf(c.spec.name)));
  }
}

bool Supervisor::ReapChildren(int* main_exit_code) {
  bool main_done = false;
  int status = 0;
  pid_t pid;
  while ((pid = waitpid(-1, &status, WNOHANG)) > 0) {
    for (auto& c : children_) {
      if (c.pid != pid) continue;
      c.pid = -1;
      const std::string how = WIFSIGNALED(status) ? absl::StrCat("killed by signal ", WTERMSIG(status))
                                                  : absl::StrCat("exited with code ", WEXITSTATUS(status));
      const bool killed = WIFSIGNALED(status);
      if (killed && c.spec.restart_when_killed && c.restarts < kMaxKilledRestarts) {
        ++c.restarts;
        c.pid = SpawnSelf(c.spec.argv, LogOf(c.spec.name));
        print_(absl::StrFormat("cluster: %s %s; restarted (pid %d, restart %d; it resumes from its newest checkpoint)",
                               c.spec.name, how, c.pid, c.restarts));
      } else if (c.spec.name == main_child_) {
        main_done = true;
        *main_exit_code = WIFEXITED(status) ? WEXITSTATUS(status) : 1;
        print_(absl::StrFormat("cluster: %s %s", c.spec.name, how));
      } else if (c.spec.restart_on_exit) {
        ++c.restarts;
        c.pid = SpawnSelf(c.spec.argv, LogOf(c.spec.name));
        print_(absl::StrFormat("cluster: %s %s; restarted (pid %d, restart %d)", c.spec.name, how, c.pid,
                               c.restarts));
      } else {
        print_(absl::StrFormat("cluster: %s %s", c.spec.name, how));
      }
    }
  }
  return main_done;
}

void Supervisor::PumpMainLog() {
  if (!follow_.is_open()) follow_.open(LogOf(main_child_));
  if (!follow_.is_open()) return;
  std::string line;
  while (std::getline(follow_, line)) {
    if (follow_.eof()) {  // partial line: keep it for later
      pending_line_ += line;
      break;
    }
    line = pending_line_ + line;
    pending_line_.clear();
    for (const auto& prefix : progress_prefixes_) {
      if (line.rfind(prefix, 0) == 0) {
        print_(line);
        break;
      }
    }
  }
  follow_.clear();
}

void Supervisor::StopAll() {
  StopPhase(/*stops_first=*/true);
  StopPhase(/*stops_first=*/false);
}

void Supervisor::StopPhase(bool stops_first) {
  for (auto& c : children_) {
    if (c.pid > 0 && c.spec.stops_first == stops_first) kill(c.pid, SIGTERM);
  }
  for (auto& c : children_) {
    if (c.pid <= 0 || c.spec.stops_first != stops_first) continue;
    int status = 0;
    for (int waited_ms = 0; waited_ms < c.spec.stop_grace_ms && waitpid(c.pid, &status, WNOHANG) == 0;
         waited_ms += 100) {
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
    }
    if (waitpid(c.pid, &status, WNOHANG) == 0) {
      kill(c.pid, SIGKILL);
      waitpid(c.pid, &status, 0);
    }
    c.pid = -1;
  }
}

}  // namespace viper::supervisor
