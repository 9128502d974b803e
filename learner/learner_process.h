// One learner rank of a run. Rank 0 serves LearnerService (episode intake, weight stream),
// gathers `steps_per_update` steps of fresh-enough episodes, sends the batch to the other ranks,
// runs the PPO update with them (c10d Gloo all-reduce), publishes the new version, writes the
// episode ledger and checkpoints. Every rank resumes from the newest checkpoint by itself.
#pragma once

#include <atomic>
#include <functional>
#include <string>

#include "absl/status/status.h"
#include "config/run_config.h"

namespace viper::learner {

struct LearnerProcessOptions {
  int rank = 0;
  std::string store_address;  // c10d TCPStore host (rank 0 listens); empty = the config's learner.host
  int store_port = 0;                       // 0: learner_port + 1
  std::atomic<bool>* stop = nullptr;        // set by SIGTERM/SIGINT: checkpoint and return
  std::function<void(const std::string&)> progress;
};

absl::Status RunLearner(const config::RunConfig& config, const LearnerProcessOptions& options);

// The episode ledger (<run>/episodes_used.tsv): one line per episode handed to the training loop,
// "actor\tincarnation\tseq\tpolicy_version\tupdate\toutcome" with outcome used, stale or lost.
// Checks it against the episode log: every acknowledged episode handed out at most once.
struct LedgerAudit {
  int64_t acknowledged = 0;  // distinct episodes in the episode log
  int64_t used = 0, stale = 0, lost = 0;
  int64_t handed_out_twice = 0;
  int64_t unknown = 0;  // in the ledger but not in the log
  int64_t pending = 0;  // acknowledged, not handed out yet
};
absl::StatusOr<LedgerAudit> AuditRun(const std::string& run_dir);

}  // namespace viper::learner
