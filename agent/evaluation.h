// Success rate and mean length of successful episodes per task type, laid out like the paper's
// Table 1, for any agent (policy, random, text oracle) and for the rule-based expert.
#pragma once

#include <array>
#include <string>
#include <utility>
#include <vector>

#include "absl/status/statusor.h"
#include "agent/episode_runner.h"
#include "env/catalog.h"
#include "nlohmann/json.hpp"

namespace viper::agent {

class SuccessTable {
 public:
  void Add(absl::string_view task_type, bool won, int length);
  int episodes() const;
  double success(int task) const;  // task = static_cast<int>(env::TaskType); NaN without episodes
  double mean_success_length(int task) const;
  double average_success() const;  // mean over task types that have episodes (the paper's "Avg")
  nlohmann::json ToJson() const;

 private:
  struct Cell {
    int episodes = 0, wins = 0;
    double win_length_sum = 0;
  };
  std::array<Cell, env::kNumTaskTypes> cells_{};
};

// "| agent | Pick | Look | Clean | Heat | Cool | Pick2 | Avg |" rows of success (and a second
// block of mean successful lengths).
std::string FormatTable(const std::vector<std::pair<std::string, SuccessTable>>& rows);

struct EvaluationOptions {
  env::Split split = env::Split::kValidUnseen;
  int max_games = 0;  // 0 = the whole split
  int num_envs = 8;
  env::EnvOptions env;
  std::function<void(const std::string&)> progress;
};

// Plays every game of the split once with `chooser` reading `describer`.
absl::StatusOr<SuccessTable> Evaluate(const EvaluationOptions& options, Describer* describer, ActionChooser* chooser);
// The rule-based expert (text only).
absl::StatusOr<SuccessTable> EvaluateExpert(const EvaluationOptions& options);

}  // namespace viper::agent
