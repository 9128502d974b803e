#include "agent/evaluation.h"

#include <cmath>
#include <limits>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "common/status_macros.h"
#include "env/service/env_batch.h"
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

absl::StatusOr<SuccessTable> Evaluate(const EvaluationOptions& options, Describer* describer, ActionChooser* chooser) {
  VIPER_ASSIGN_OR_RETURN(auto set, env::GameSet::Create(options.split, options.env.seed));
  const int games = options.max_games > 0 ? std::min(options.max_games, set.size()) : set.size();
  env::LocalEnvBatch envs(std::max(1, options.num_envs));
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
  VIPER_ASSIGN_OR_RETURN(auto set, env::GameSet::Create(options.split, options.env.seed));
  const int games = options.max_games > 0 ? std::min(options.max_games, set.size()) : set.size();
  env::EnvOptions eo = options.env;
  eo.render = false;
  env::HouseholdEnv household(eo);
  SuccessTable table;
  for (int g = 0; g < games; ++g) {
    VIPER_ASSIGN_OR_RETURN(auto game, set.Generate(g));
    VIPER_ASSIGN_OR_RETURN(auto summary, env::RunExpertEpisode(household, game, nullptr, {}));
    table.Add(env::TaskTypeName(game.task.type), summary.won, summary.steps);
  }
  return table;
}

}  // namespace viper::agent
