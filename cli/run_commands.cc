// viper learner ppo, viper actor, viper learner audit, viper cluster: the distributed run.
#include <signal.h>

#include <atomic>
#include <filesystem>
#include <iostream>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/synchronization/mutex.h"
#include "actor/actor_process.h"
#include "cli/commands.h"
#include "common/file_io.h"
#include "learner/learner_process.h"
#include "config/run_config.h"
#include "supervisor/supervisor.h"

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
  auto config = config::LoadRunConfig(p.GetString("config"));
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
  auto config = config::LoadRunConfig(p.GetString("config"));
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

int Cluster(const Args& args) {
  ArgParser p("cluster", "Starts a whole run on this machine as processes: the captioning service, the learner ranks "
                         "and the actors; restarts crashed actors, prints the learner's line per update, stops "
                         "cleanly on Ctrl-C. Writes runs/<name>/ (config, logs/, metrics.csv, checkpoints/).");
  p.AddRequired("config", "run config (YAML)");
  int code = 0;
  if (!ParseOrExit(p, args, &code)) return code;
  const std::string config_path = p.GetString("config");
  auto config = config::LoadRunConfig(config_path);
  if (!config.ok()) return Fail(config.status());
  namespace fs = std::filesystem;
  const fs::path run_dir = config->run_dir();
  std::error_code ec;
  fs::create_directories(run_dir / "logs", ec);
  if (ec) return Fail(absl::InternalError(absl::StrCat("cannot create ", run_dir.string(), ": ", ec.message())));
  fs::copy_file(config_path, run_dir / "config.yaml", fs::copy_options::overwrite_existing, ec);
  InstallStopHandlers();

  std::string token_file;
  if (!config->auth_token.empty()) {
    token_file = (run_dir / ".auth_token").string();
    (void)WriteFileAtomically(token_file, config->auth_token);
    fs::permissions(token_file, fs::perms::owner_read | fs::perms::owner_write, ec);
  }
  supervisor::Supervisor supervisor(supervisor::ClusterChildren(*config, config_path, token_file),
                                    (run_dir / "logs").string(), "learner-0", {"update ", "learner:"}, Print);
  const int exit_code = supervisor.Run(&g_stop);
  Print(absl::StrFormat("cluster: stopped; run folder %s", run_dir.string()));
  return exit_code;
}

}  // namespace viper::cli
