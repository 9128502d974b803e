// viper bench system: env steps/s of the whole local cluster with 1, 2 and 4 actors (tiny models,
// real processes), and the time to broadcast a Mistral-7B-sized LoRA (r 32 on q, k, v, o: 27.3M
// parameters, float32) from the learner's WatchWeights stream to 8 watching actors on loopback.
#include <fcntl.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <regex>
#include <thread>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_split.h"
#include "actor/learner_client.h"
#include "bench/bench_commands.h"
#include "bench/mistral_lora.h"
#include "supervisor/process.h"
#include "common/file_io.h"
#include "common/status_macros.h"
#include "learner/service/episode_intake.h"
#include "learner/service/learner_server.h"
#include "learner/service/weight_publisher.h"
#include "nlohmann/json.hpp"

namespace viper::bench {

namespace {

absl::StatusOr<nlohmann::json> BenchBroadcast(int watchers, int versions) {
  const std::string dir = (std::filesystem::temp_directory_path() / absl::StrCat("viper-bench-", getpid())).string();
  std::filesystem::create_directories(dir);
  auto intake = learner::EpisodeIntake::Open(dir, 0);
  if (!intake.ok()) return intake.status();
  learner::WeightPublisher publisher;
  learner::LearnerServerOptions so;
  so.intake = intake->get();
  so.publisher = &publisher;
  auto server = learner::StartLearnerServer(so);
  if (!server.ok()) return server.status();
  const std::string target = absl::StrCat("127.0.0.1:", (*server)->port());
  std::vector<std::unique_ptr<actor::WeightWatcher>> ws;
  for (int i = 0; i < watchers; ++i) {
    actor::WeightWatcherOptions wo;
    wo.actor_id = absl::StrCat("bench-", i);
    wo.log = [](absl::string_view) {};
    ws.push_back(std::make_unique<actor::WeightWatcher>(actor::CreateLearnerChannel(target), wo));
  }
  int64_t params = 0, bytes = 0;
  std::vector<double> seconds;
  for (int v = 0; v < versions; ++v) {
    protocol::WeightSet set = Mistral7bLora(v, 32);
    params = bytes = 0;
    for (const auto& t : set.tensors) {
      params += t.shape[0] * t.shape[1];
      bytes += static_cast<int64_t>(t.bytes.size());
    }
    const auto t0 = std::chrono::steady_clock::now();
    if (auto s = publisher.Publish(std::move(set)); !s.ok()) return s;
    for (auto& w : ws) {
      auto got = w->WaitForVersion(v, absl::Seconds(120));
      if (!got.ok()) return got.status();
      if (*got == nullptr) return absl::DeadlineExceededError("a watcher did not get the weights in 120 s");
    }
    seconds.push_back(std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
  }
  for (auto& w : ws) w->Stop();
  (*server)->Shutdown();
  std::filesystem::remove_all(dir);
  std::sort(seconds.begin(), seconds.end());
  return nlohmann::json{{"watchers", watchers}, {"lora_parameters", params}, {"bytes_per_version", bytes},
                        {"versions", versions}, {"seconds_median", seconds[seconds.size() / 2]},
                        {"seconds_all", seconds},
                        {"gbit_per_s_total", bytes * 8.0 * watchers / seconds[seconds.size() / 2] / 1e9}};
}

// Runs `viper cluster` with `actors` actors for `seconds`, then stops it; env steps from the
// actors' final log lines.
absl::StatusOr<nlohmann::json> BenchCluster(const std::string& base_config, int actors, double seconds,
                                            const std::string& runs_dir) {
  const std::string name = absl::StrCat("bench-system-", actors);
  const std::string config_path = absl::StrCat(runs_dir, "/", name, ".yaml");
  std::filesystem::remove_all(absl::StrCat(runs_dir, "/", name));
  VIPER_ASSIGN_OR_RETURN(std::string text, ReadTextFile(base_config));
  text = std::regex_replace(text, std::regex("name: [^\\n]*"), "name: " + name, std::regex_constants::format_first_only);
  text = std::regex_replace(text, std::regex("dir: [^\\n]*"), "dir: " + runs_dir, std::regex_constants::format_first_only);
  text = std::regex_replace(text, std::regex("count: [0-9]+"), absl::StrCat("count: ", actors));
  text = std::regex_replace(text, std::regex("updates: [0-9]+"), "updates: 100000");
  text = std::regex_replace(text, std::regex("metrics_port(_base)?: [0-9]+"), "metrics_port$1: 0");
  VIPER_RETURN_IF_ERROR(WriteFileAtomically(config_path, text));
  const pid_t pid = supervisor::SpawnSelf({"viper", "cluster", "--config", config_path}, "/dev/null");
  std::this_thread::sleep_for(std::chrono::duration<double>(seconds));
  kill(pid, SIGINT);
  int status = 0;
  waitpid(pid, &status, 0);
  int64_t steps = 0, updates = 0;
  for (int i = 0; i < actors; ++i) {
    auto log = ReadTextFile(absl::StrCat(runs_dir, "/", name, "/logs/actor-", i, ".log"));
    if (!log.ok()) continue;
    const std::string s = *log;
    static const std::regex kStopped("stopped after \\d+ episodes \\((\\d+) env steps\\)");
    for (std::sregex_iterator it(s.begin(), s.end(), kStopped), end;
         it != end; ++it) {
      steps += std::stoll((*it)[1]);
    }
  }
  auto csv = ReadTextFile(absl::StrCat(runs_dir, "/", name, "/metrics.csv"));
  if (csv.ok()) {
    for (absl::string_view line : absl::StrSplit(*csv, '\n', absl::SkipEmpty())) {
      if (line.rfind("unix", 0) == 0) continue;
      ++updates;
    }
  }
  return nlohmann::json{{"actors", actors}, {"seconds", seconds}, {"env_steps", steps},
                        {"env_steps_per_second", steps / seconds}, {"updates", updates}};
}

}  // namespace

int BenchSystem(const Args& args) {
  ArgParser p("bench system", "Whole-cluster env steps/s with 1, 2 and 4 actors (real processes, tiny models), and "
                              "the broadcast time of a Mistral-7B-sized LoRA (27.3M parameters) to 8 actors.");
  p.AddString("config", "configs/bench-system.yaml", "run config the cluster runs use (actors.count is overridden)");
  p.AddString("actors", "1,2,4", "actor counts");
  p.AddDouble("seconds", 60, "wall time per cluster run (includes start-up)");
  p.AddInt("watchers", 8, "actors receiving the broadcast");
  p.AddInt("versions", 3, "broadcasts timed (median reported)");
  p.AddBool("skip-cluster", "only the broadcast");
  p.AddBool("json", "print JSON");
  int code = 0;
  if (!ParseOrExit(p, args, &code)) return code;
  nlohmann::json out;
  auto b = BenchBroadcast(static_cast<int>(p.GetInt("watchers")), static_cast<int>(p.GetInt("versions")));
  if (!b.ok()) return Fail(b.status());
  out["broadcast"] = *b;
  if (!p.GetBool("skip-cluster")) {
    out["cluster"] = nlohmann::json::array();
    for (absl::string_view a : absl::StrSplit(p.GetString("actors"), ',', absl::SkipEmpty())) {
      auto r = BenchCluster(p.GetString("config"), std::stoi(std::string(a)), p.GetDouble("seconds"), "runs");
      if (!r.ok()) return Fail(r.status());
      out["cluster"].push_back(*r);
      if (!p.GetBool("json")) std::cerr << r->dump() << std::endl;
    }
  }
  std::cout << out.dump(p.GetBool("json") ? 1 : -1) << std::endl;
  return 0;
}

}  // namespace viper::bench
