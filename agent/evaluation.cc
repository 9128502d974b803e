#include "agent/evaluation.h"

#include <cmath>
#include <limits>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "common/status_macros.h"
#include "env/service/env_batch.h"
#include "env/service/env_source.h"
#include <unistd.h>
#include "env/household_env.h"
#include "env/rollout.h"

namespace viper::agent {

void SuccessTable::Add(absl::string_view task_type, bool won, int length) {
  env::TaskType t;
  if (!env::ParseTaskType(task_type, &t)) return;
  Cell& c = cells_[static_cast<int>(t)];
  ++c.episodes;
  if (won) {
    ++c.wins;
    c.win_length_sum += length;
  }
}

int SuccessTable::episodes() const {
  int n = 0;
  for (const Cell& c : cells_) n += c.episodes;
  return n;
}

double SuccessTable::success(int task) const {
  const Cell& c = cells_[task];
  return c.episodes == 0 ? std::numeric_limits<double>::quiet_NaN() : static_cast<double>(c.wins) / c.episodes;
}

double SuccessTable::mean_success_length(int task) const {
  const Cell& c = cells_[task];
  return c.wins == 0 ? std::numeric_limits<double>::quiet_NaN() : c.win_length_sum / c.wins;
}

double SuccessTable::average_success() const {
  double sum = 0;
  int n = 0;
  for (int t = 0; t < env::kNumTaskTypes; ++t) {
    if (cells_[t].episodes == 0) continue;
    sum += success(t);
    ++n;
  }
  return n == 0 ? std::numeric_limits<double>::quiet_NaN() : sum / n;
}

nlohmann::json SuccessTable::ToJson() const {
  nlohmann::json per_task = nlohmann::json::object();
  for (int t = 0; t < env::kNumTaskTypes; ++t) {
    const Cell& c = cells_[t];
    nlohmann::json j = {{"episodes", c.episodes}, {"wins", c.wins}};
    j["success"] = c.episodes ? nlohmann::json(success(t)) : nlohmann::json(nullptr);
    j["mean_success_length"] = c.wins ? nlohmann::json(mean_success_length(t)) : nlohmann::json(nullptr);
    per_task[std::string(env::TaskTypeName(static_cast<env::TaskType>(t)))] = j;
  }
  const double avg = average_success();
  return {{"episodes", episodes()}, {"per_task", per_task},
          {"average_success", std::isnan(avg) ? nlohmann::json(nullptr) : nlohmann::json(avg)}};
}

std::string FormatTable(const std::vector<std::pair<std::string, SuccessTable>>& rows) {
  size_t width = 5;
  for (const auto& [name, _] : rows) width = std::max(width, name.size());
  auto num = [](double v, const char* fmt) { return std::isnan(v) ? std::string("  -  ") : absl::StrFormat(fmt, v); };
  std::string out;
  for (int block = 0; block < 2; ++block) {
    out += absl::StrFormat("%-*s |", width, block == 0 ? "success" : "length");
    for (env::TaskType t : env::kAllTaskTypes) absl::StrAppendFormat(&out, " %5s |", env::TaskTypeShortName(t));
    out += block == 0 ? "   Avg |\n" : "\n";
    for (const auto& [name, table] : rows) {
      absl::StrAppendFormat(&out, "%-*s |", width, name);
      for (int t = 0; t < env::kNumTaskTypes; ++t) {
        const double v = block == 0 ? table.success(t) : table.mean_success_length(t);
        absl::StrAppend(&out, " ", num(v, block == 0 ? "%5.2f" : "%5.1f"), " |");
      }
      if (block == 0) absl::StrAppend(&out, " ", num(table.average_success(), "%5.2f"), " |");
      out += "\n";
    }
    if (block == 0) out += "\n";
  }
  return out;
}

namespace {

// The environments the options name (built-in in-process, or an EnvService) and how many games
// of the split to play.
struct EvaluationEnvs {
  std::unique_ptr<env::BatchedEnv> envs;
  int games = 0;
};

absl::StatusOr<EvaluationEnvs> OpenEvaluationEnvs(const EvaluationOptions& options) {
  EvaluationEnvs out;
  VIPER_ASSIGN_OR_RETURN(out.envs, env::OpenEnvs(options.env.source, std::max(1, options.num_envs),
                                                 absl::StrCat("eval-", getpid())));
  VIPER_ASSIGN_OR_RETURN(std::vector<env::GameInfo> listed,
                         out.envs->ListGames(options.split, options.env.seed));
  const int size = static_cast<int>(listed.size());
  out.games = options.max_games > 0 ? std::min(options.max_games, size) : size;
  return out;
}

}  // namespace

absl::StatusOr<SuccessTable> Evaluate(const EvaluationOptions& options, Describer* describer, ActionChooser* chooser) {
  VIPER_ASSIGN_OR_RETURN(EvaluationEnvs opened, OpenEvaluationEnvs(options));
  const int games = opened.games;
  env::BatchedEnv& envs = *opened.envs;
  RunnerOptions ro;
  ro.num_envs = std::max(1, std::min(options.num_envs, games));
  ro.env = options.env;
  ro.env.render = describer->needs_frames();
  ro.actor_id = "eval";
  EpisodeRunner runner(&envs, describer, chooser, ro);
  int next = 0;
  SuccessTable table;
  VIPER_RETURN_IF_ERROR(runner.Run(
      [&]() -> std::optional<GameRef> {
        if (next >= games) return std::nullopt;
        return GameRef{options.split, next++};
      },
      [&](protocol::Episode e) {
        table.Add(e.task_type, e.won, static_cast<int>(e.steps.size()));
        if (options.progress && table.episodes() % 20 == 0) {
          options.progress(absl::StrFormat("eval %s: %d/%d episodes, success so far %.2f", env::SplitName(options.split),
                                           table.episodes(), games, table.average_success()));
        }
        return absl::OkStatus();
      }));
  return table;
}

absl::StatusOr<SuccessTable> EvaluateExpert(const EvaluationOptions& options) {
  VIPER_ASSIGN_OR_RETURN(EvaluationEnvs opened, OpenEvaluationEnvs(options));
  env::EnvOptions eo = options.env;
  eo.render = false;
  const int slots = std::max(1, std::min(options.num_envs, opened.games));
  SuccessTable table;
  // Slots play games next, next+1, ... ; each steps with its observation's expert_action.
  int next = 0;
  std::vector<env::EnvObservation> current(slots);
  std::vector<bool> active(slots, false);
  auto start = [&](int slot) -> absl::Status {
    if (next >= opened.games) return absl::OkStatus();
    VIPER_ASSIGN_OR_RETURN(std::vector<env::EnvObservation> obs,
                           opened.envs->Reset({{slot, options.split, next++, eo}}));
    current[slot] = std::move(obs[0]);
    active[slot] = true;
    return absl::OkStatus();
  };
  for (int s = 0; s < slots; ++s) VIPER_RETURN_IF_ERROR(start(s));
  while (true) {
    std::vector<env::EnvStepItem> items;
    for (int s = 0; s < slots; ++s) {
      if (!active[s]) continue;
      if (current[s].done || current[s].expert_action.empty()) {
        table.Add(current[s].task_type, current[s].won, current[s].steps);
        if (options.progress && table.episodes() % 20 == 0) {
          options.progress(absl::StrFormat("eval expert %s: %d/%d episodes",
                                           env::SplitName(options.split), table.episodes(), opened.games));
        }
        active[s] = false;
        VIPER_RETURN_IF_ERROR(start(s));
        if (!active[s]) continue;
      }
      items.push_back({s, current[s].expert_action});
    }
    if (items.empty()) break;
    VIPER_ASSIGN_OR_RETURN(std::vector<env::EnvObservation> obs, opened.envs->Step(items));
    for (env::EnvObservation& o : obs) current[o.slot] = std::move(o);
  }
  return table;
}

}  // namespace viper::agent
