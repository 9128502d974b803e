// The run config of `viper cluster`, `viper learner ppo` and `viper actor` (YAML). Every key is
// optional with the defaults below; an unknown key or a bad value is an error naming the file
// and the key. `env:` is the environment section every env command reads.
#pragma once

#include <string>

#include "absl/status/statusor.h"
#include "common/tls_options.h"
#include "env/env_options.h"
#include "config/ppo_options.h"
#include "nlohmann/json.hpp"

namespace viper::config {

struct RunConfig {
  // run:
  std::string name = "run";
  std::string runs_dir = "runs";  // the run lives in <runs_dir>/<name>/
  uint64_t seed = 1;
  std::string auth_token;  // shared token of every service (also $VIPER_AUTH_TOKEN)
  // Host every server of a process listens on (gRPC and /metrics): 127.0.0.1 keeps a local run
  // private; 0.0.0.0 (or the pod's address) when actors and learners run on different machines.
  std::string bind_host = "127.0.0.1";
  // tls: (top-level section; see common/tls_options.h): every gRPC server of the run serves with
  // it and every client verifies with it. Off (no ca_file): plaintext, for loopback development.
  TlsOptions tls;
  // policy:
  std::string policy_base;       // Hugging Face folder of the base model
  std::string policy_init;       // checkpoint (adapter + value head) to start from; may be empty
  std::string normalisation = "token_mean";  // token_mean | sum
  // pi = softmax(scores / temperature) for acting and PPO; greedy evaluation ignores it. < 1
  // samples closer to the greedy path, so the episodes PPO learns from are the ones where
  // greedy play itself is uncertain rather than the policy's low-probability slips.
  double temperature = 1.0;
  std::string perception = "caption";        // caption | text_oracle | ground_truth
  std::string device = "cpu";     // cpu | cuda | cuda:N, for learner ranks and actors alike
  std::string dtype = "float32";  // float32 | bfloat16 | float16 (the base model's weights)
  // captioner:
  std::string captioner_model = "runs/captioner";
  int captioner_port = 50071;
  std::string captioner_host = "127.0.0.1";  // where actors reach the captioning service
  std::string captioner_device = "cpu";      // where `viper cluster` runs the captioner
  int captioner_max_batch = 16;
  int captioner_max_wait_ms = 5;
  // learner:
  int learner_port = 50070;
  // Where actors reach rank 0's LearnerService and other ranks its c10d store (learner_port + 1).
  std::string learner_host = "127.0.0.1";
  int ranks = 1;
  // c10d backend of the learner ranks: gloo (CPU tensors, the default) or nccl (needs device
  // cuda; a one-rank nccl learner still runs its reductions through NCCL).
  std::string learner_backend = "gloo";
  int updates = 20;
  int steps_per_update = 400;
  int max_policy_lag = 1;
  // Lockstep: every update learns from exactly `episodes_per_update` episodes, an equal share from
  // each of actors 0..count-1, all acted by the version before it, in (actor, seq) order; actors
  // play their share, then wait for the next version. The same seeds then give the same training
  // on any machine, however fast its processes are (the asynchronous default takes whatever
  // arrives first). Needs max_policy_lag 0; steps_per_update is not used.
  bool lockstep = false;
  int episodes_per_update = 0;
  int LockstepShare() const;  // episodes each actor plays per version in lockstep
  int checkpoint_every = 5;
  // Episodes are refused while the run folder's disk has less free than this (MiB): what
  // checkpoints, the ledger and metrics.csv need. A full disk is then waited out, not crashed on.
  int min_free_mb = 256;
  int keep_checkpoints = 3;
  int learner_metrics_port = 0;  // 0 = no /metrics
  int threads = 1;               // torch threads per process
  PpoOptions ppo;
  // actors:
  int actors = 2;
  int envs_per_actor = 4;
  std::string actor_split = "train";
  int actor_metrics_port_base = 0;  // actor i serves /metrics on base + i; 0 = off
  // Usable steps (of episodes within max_policy_lag of the actor's version) an actor sends with
  // one policy version before it waits for the next: keeps actors from producing episodes the
  // learner would drop as stale. 0: ceil(steps_per_update / actors), exactly what one update
  // consumes (a surplus only ages into stale episodes); -1: never wait.
  int steps_per_version = 0;
  int ActorStepsPerVersion() const;
  // env:
  env::EnvOptions env;

  std::string run_dir() const { return runs_dir + "/" + name; }
  // What a resumed learner must agree with (policy, PPO, batch shape, seed, ranks).
  nlohmann::json TrainingFingerprint() const;
  absl::Status Validate() const;
};

absl::StatusOr<RunConfig> ParseRunConfig(const std::string& yaml_text, const std::string& source);
absl::StatusOr<RunConfig> LoadRunConfig(const std::string& path);

}  // namespace viper::config
