// Learner checkpoints: the PEFT adapter + value head, the optimizer state, counters, the RNG
// position, the episode log's consumed offset (the dedup state lives in that log) and the config,
// written to a temporary folder, fsynced, and renamed to ckpt-<updates>; the last K are kept.
// A half-written checkpoint is never visible under its final name.
#pragma once

#include <optional>
#include <string>

#include <torch/torch.h>

#include "absl/status/statusor.h"
#include "agent/policy.h"
#include "nlohmann/json.hpp"

namespace viper::learner {

struct LearnerState {
  int64_t policy_version = 0;
  int64_t updates = 0;
  uint64_t wal_consumed_offset = 0;
  uint64_t rng_counter = 0;   // the update loop's seeds derive from (seed, counter)
  nlohmann::json counters = nlohmann::json::object();  // episodes used, discarded, env steps, ...
};

// Writes <root>/ckpt-<updates, 8 digits>. `config` is the training config as JSON; it is stored
// and compared on resume.
absl::Status WriteCheckpoint(const std::string& root, const LearnerState& state, const agent::Policy& policy,
                             torch::optim::Optimizer& optimizer, const nlohmann::json& config, int keep_last);

// Removes the unfinished checkpoint folders (.tmp-ckpt-<n>-<pid>) of learner processes that no
// longer run (killed mid-write); returns their names.
std::vector<std::string> RemoveAbandonedCheckpoints(const std::string& root);

// The newest complete checkpoint folder under `root`, if any.
std::optional<std::string> LatestCheckpoint(const std::string& root);

// Reads a checkpoint into `policy` and `optimizer`. A config that differs from the stored one in
// any key is FAILED_PRECONDITION naming the keys and both values.
absl::StatusOr<LearnerState> ReadCheckpoint(const std::string& dir, agent::Policy* policy,
                                            torch::optim::Optimizer* optimizer, const nlohmann::json& config);

// Keys whose values differ between two flat-or-nested JSON objects ("ppo.clip: 0.2 vs 0.3").
std::vector<std::string> ConfigDifferences(const nlohmann::json& stored, const nlohmann::json& current);

}  // namespace viper::learner
