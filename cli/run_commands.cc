// viper learner ppo, viper actor, viper learner audit, viper cluster: the distributed run.
#include <fcntl.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <map>
#include <thread>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/synchronization/mutex.h"
#include "actor/actor_process.h"
#include "cli/commands.h"
#include "common/file_io.h"
#include "learner/learner_process.h"
#include "learner/run_config.h"

namespace viper::cli {

namespace {

std::atomic<bool> g_stop{false};
extern "C" void OnStopSignal(int) { g_stop.store(true); }

void InstallStopHandlers() {
  struct sigaction sa = {};
  sa.sa_handler = OnStopSignal;
  sigemptyset(&sa.sa_mask);
  sigaction(SIGTERM, &sa, nullptr);
  sigaction(SIGINT, &sa, nullptr);
}

absl::Mutex g_print_mu;
void Print(const std::string& line) {
  absl::MutexLock l(&g_print_mu);
  std::cout << line << std::endl;
}

}  // namespace

int LearnerPpo(const Args& args) {
  ArgParser p("learner ppo", "One PPO learner rank of a run (rank 0 serves LearnerService, publishes weights and "
                             "checkpoints). Resumes from the run's newest checkpoint by itself; SIGTERM checkpoints "
                             "and exits.");
  p.AddRequired("config", "run config (YAML)");
  p.AddInt("rank", 0, "this rank (0..learner.ranks-1)");
  int code = 0;
  if (!ParseOrExit(p, args, &code)) return code;
  auto config = learner::LoadRunConfig(p.GetString("config"));
  if (!config.ok()) return Fail(config.status());
  InstallStopHandlers();
  learner::LearnerProcessOptions o;
  o.rank = static_cast<int>(p.GetInt("rank"));
  o.stop = &g_stop;
  o.progress = Print;
  if (auto s = learner::RunLearner(*config, o); !s.ok()) return Fail(s);
  return 0;
}

int Actor(const Args& args) {
  ArgParser p("actor", "One actor process of a run: environments, batched captions, the local policy kept current "
                       "from the learner's weight stream, episodes sent until acknowledged.");
  p.AddRequired("config", "run config (YAML)");
  p.AddInt("index", 0, "actor index (its id is actor-<index>)");
  p.AddInt("episodes", 0, "stop after this many episodes (0 = until stopped)");
  p.AddInt("metrics-port", 0, "/metrics port (0 = actors.metrics_port_base + index; one port per pod on Kubernetes)");
  int code = 0;
  if (!ParseOrExit(p, args, &code)) return code;
  auto config = learner::LoadRunConfig(p.GetString("config"));
  if (!config.ok()) return Fail(config.status());
  InstallStopHandlers();
  actor::ActorProcessOptions o;
  o.index = static_cast<int>(p.GetInt("index"));
  o.max_episodes = p.GetInt("episodes");
  o.metrics_port = static_cast<int>(p.GetInt("metrics-port"));
  o.stop = &g_stop;
  o.progress = Print;
  if (auto s = actor::RunActor(*config, o); !s.ok()) return Fail(s);
  return 0;
}

int LearnerAudit(const Args& args) {
  ArgParser p("learner audit", "Checks a run's episode ledger against its episode log: every acknowledged episode "
                               "handed to training at most once (used, or discarded as stale / from a lost version).");
  p.AddRequired("run", "run folder (runs/<name>)");
  p.AddBool("json", "print JSON");
  int code = 0;
  if (!ParseOrExit(p, args, &code)) return code;
  auto a = learner::AuditRun(p.GetString("run"));
  if (!a.ok()) return Fail(a.status());
  std::cout << absl::StrFormat(
                   "{\"acknowledged\": %d, \"used\": %d, \"stale\": %d, \"lost_version\": %d, \"pending\": %d, "
                   "\"handed_out_twice\": %d, \"unknown\": %d}",
                   a->acknowledged, a->used, a->stale, a->lost, a->pending, a->handed_out_twice, a->unknown)
            << std::endl;
  return a->handed_out_twice == 0 && a->unknown == 0 ? 0 : 1;
}

namespace {

struct Child {
  std::string name;
  std::vector<std::string> argv;
  pid_t pid = -1;
  int restarts = 0;
  bool restart_on_exit = false;
};


}  // namespace

pid_t SpawnViper(const std::vector<std::string>& argv, const std::string& output_path) {
  const pid_t pid = fork();
  if (pid != 0) return pid;
  setpgid(0, 0);  // Ctrl-C reaches the parent only; it stops its children in order
  const int fd = ::open(output_path.c_str(), O_WRONLY | O_CREAT | O_APPEND, 0644);
  if (fd >= 0) {
    dup2(fd, 1);
    dup2(fd, 2);
  }
  std::vector<char*> args;
  for (const auto& a : argv) args.push_back(const_cast<char*>(a.c_str()));
  args.push_back(nullptr);
  execv("/proc/self/exe", args.data());
  _exit(127);
}

int Cluster(const Args& args) {
  ArgParser p("cluster", "Starts a whole run on this machine as processes: the captioning service, the learner ranks "
                         "and the actors; restarts crashed actors, prints the learner's line per update, stops "
                         "cleanly on Ctrl-C. Writes runs/<name>/ (config, logs/, metrics.csv, checkpoints/).");
  p.AddRequired("config", "run config (YAML)");
  int code = 0;
  if (!ParseOrExit(p, args, &code)) return code;
  const std::string config_path = p.GetString("config");
  auto config = learner::LoadRunConfig(config_path);
  if (!config.ok()) return Fail(config.status());
  namespace fs = std::filesystem;
  const fs::path run_dir = config->run_dir();
  std::error_code ec;
  fs::create_directories(run_dir / "logs", ec);
  if (ec) return Fail(absl::InternalError(absl::StrCat("cannot create ", run_dir.string(), ": ", ec.message())));
  fs::copy_file(config_path, run_dir / "config.yaml", fs::copy_options::overwrite_existing, ec);
  InstallStopHandlers();

  std::vector<Child> children;
  std::string token_file;
  if (!config->auth_token.empty()) {
    token_file = (run_dir / ".auth_token").string();
    (void)WriteFileAtomically(token_file, config->auth_token);
    fs::permissions(token_file, fs::perms::owner_read | fs::perms::owner_write, ec);
  }
  if (config->perception == "caption") {
    Child c{"captioner", {"viper", "captioner", "serve", "--model", config->captioner_model, "--port",
                          absl::StrCat(config->captioner_port), "--max-batch", absl::StrCat(config->captioner_max_batch),
                          "--max-wait-ms", absl::StrCat(config->captioner_max_wait_ms), "--address", config->bind_host,
                          "--metrics-address", "", "--device", config->captioner_device}};
    if (!token_file.empty()) c.argv.insert(c.argv.end(), {"--auth-token-file", token_file});
    c.restart_on_exit = true;
    children.push_back(c);
  }
  for (int r = 0; r < config->ranks; ++r) {
    children.push_back({absl::StrCat("learner-", r),
                        {"viper", "learner", "ppo", "--config", config_path, "--rank", absl::StrCat(r)}});
  }
  for (int i = 0; i < config->actors; ++i) {
    Child c{absl::StrCat("actor-", i), {"viper", "actor", "--config", config_path, "--index", absl::StrCat(i)}};
    c.restart_on_exit = true;
    children.push_back(c);
  }
  auto log_of = [&](const Child& c) { return (run_dir / "logs" / (c.name + ".log")).string(); };
  for (auto& c : children) {
    c.pid = SpawnViper(c.argv, log_of(c));
    Print(absl::StrFormat("cluster: started %s (pid %d), log %s", c.name, c.pid, log_of(c)));
  }

  // Follow learner-0's log for its per-update lines.
  std::ifstream follow;
  std::string pending_line;
  int exit_code = 0;
  bool learner_done = false;
  auto pump_log = [&] {
    if (!follow.is_open()) follow.open(log_of(children[config->perception == "caption" ? 1 : 0]));
    if (!follow.is_open()) return;
    std::string line;
    while (std::getline(follow, line)) {
      if (follow.eof()) {  // partial line: keep it for later
        pending_line += line;
        break;
      }
      line = pending_line + line;
      pending_line.clear();
      if (line.rfind("update ", 0) == 0 || line.rfind("learner:", 0) == 0) Print(line);
    }
    follow.clear();
  };
  while (!learner_done && !g_stop.load()) {
    std::this_thread::sleep_for(std::chrono::milliseconds(200));
    pump_log();
    int status = 0;
    pid_t pid;
    while ((pid = waitpid(-1, &status, WNOHANG)) > 0) {
      for (auto& c : children) {
        if (c.pid != pid) continue;
        c.pid = -1;
        const std::string how = WIFSIGNALED(status) ? absl::StrCat("killed by signal ", WTERMSIG(status))
                                                    : absl::StrCat("exited with code ", WEXITSTATUS(status));
        if (c.name == "learner-0") {
          learner_done = true;
          exit_code = WIFEXITED(status) ? WEXITSTATUS(status) : 1;
          Print(absl::StrFormat("cluster: learner-0 %s", how));
        } else if (c.restart_on_exit) {
          ++c.restarts;
          c.pid = SpawnViper(c.argv, log_of(c));
          Print(absl::StrFormat("cluster: %s %s; restarted (pid %d, restart %d)", c.name, how, c.pid, c.restarts));
        } else {
          Print(absl::StrFormat("cluster: %s %s", c.name, how));
        }
      }
    }
  }
  pump_log();
  if (g_stop.load()) Print("cluster: stopping (learners checkpoint first)");
  // Learners first (they checkpoint on SIGTERM), then actors and the captioner.
  for (int phase = 0; phase < 2; ++phase) {
    for (auto& c : children) {
      const bool is_learner = c.name.rfind("learner-", 0) == 0;
      if (c.pid > 0 && is_learner == (phase == 0)) kill(c.pid, SIGTERM);
    }
    for (auto& c : children) {
      const bool is_learner = c.name.rfind("learner-", 0) == 0;
      if (c.pid <= 0 || is_learner != (phase == 0)) continue;
      int status = 0;
      // A learner finishes its update before it checkpoints: give it time.
      const int tenths = is_learner ? 1800 : 300;
      for (int i = 0; i < tenths && waitpid(c.pid, &status, WNOHANG) == 0; ++i) {
        std::this_thread::sleep_for(std::chrono::milliseconds(100));
      }
      if (waitpid(c.pid, &status, WNOHANG) == 0) {
        kill(c.pid, SIGKILL);
        waitpid(c.pid, &status, 0);
      }
      c.pid = -1;
    }
  }
  pump_log();
  Print(absl::StrFormat("cluster: stopped; run folder %s", run_dir.string()));
  return exit_code;
}

}  // namespace viper::cli
