// One actor process: E in-process environments, one batched caption request per step for all of
// them (captioning service), the local policy (base + current LoRA from the learner's weight
// stream, swapped between steps), sampling, and every finished episode sent to the learner with
// its identity through a bounded outbox that resends until acknowledged.
#pragma once

#include <atomic>
#include <functional>
#include <string>

#include "absl/status/status.h"
#include "config/run_config.h"

namespace viper::actor {

struct ActorProcessOptions {
  int index = 0;
  uint64_t incarnation = 0;  // 0: drawn at start (time + random device)
  int64_t max_episodes = 0;  // 0: until stopped
  // /metrics port; 0 = actors.metrics_port_base + index (one machine), e.g. 9480 on every pod.
  int metrics_port = 0;
  std::atomic<bool>* stop = nullptr;
  std::function<void(const std::string&)> progress;
};

absl::Status RunActor(const config::RunConfig& config, const ActorProcessOptions& options);

}  // namespace viper::actor
