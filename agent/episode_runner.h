// Plays episodes on a batch of environments: describe every frame (one call), score every
// slot's candidates (one pass), step every slot (one call). Used by actors, evaluation and BC's
// per-epoch validation, so all three act the same way.
#pragma once

#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "agent/describer.h"
#include "agent/policy.h"
#include "common/random.h"
#include "env/env_observation.h"
#include "protocol/episode.h"

namespace viper::agent {

// The decision a recorded step was scored on (what BC and PPO re-score).
inline Decision DecisionOf(const protocol::StepRecord& s) { return {s.goal, s.description, s.past_actions, s.candidates}; }

struct Choice {
  int index = 0;
  float logp = 0;   // log pi(chosen)
  float value = 0;  // V(s), 0 without a critic
};

class ActionChooser {
 public:
  virtual ~ActionChooser() = default;
  virtual absl::StatusOr<std::vector<Choice>> Choose(const std::vector<Decision>& decisions) = 0;
};

// Samples from pi (or takes its argmax when greedy) under NoGradGuard. Not owning.
class PolicyChooser final : public ActionChooser {
 public:
  PolicyChooser(const Policy* policy, bool greedy, uint64_t seed) : policy_(policy), greedy_(greedy), rng_(seed) {}
  absl::StatusOr<std::vector<Choice>> Choose(const std::vector<Decision>& decisions) override;
  // Starts the sampler's stream again from `seed` (lockstep actors: one stream per version).
  void Reseed(uint64_t seed) { rng_ = Rng(seed); }

 private:
  const Policy* policy_;
  bool greedy_;
  Rng rng_;
};

// Uniform over the admissible actions (the random baseline).
class RandomChooser final : public ActionChooser {
 public:
  explicit RandomChooser(uint64_t seed) : rng_(seed) {}
  absl::StatusOr<std::vector<Choice>> Choose(const std::vector<Decision>& decisions) override;

 private:
  Rng rng_;
};

struct GameRef {
  env::Split split = env::Split::kTrain;
  int index = 0;
};

struct RunnerOptions {
  int num_envs = 4;
  env::EnvOptions env;  // rendering is switched on when the describer needs frames
  std::string actor_id = "local";
  uint64_t incarnation = 0;
  uint64_t first_seq = 0;
};

class EpisodeRunner {
 public:
  // Not owning.
  EpisodeRunner(env::BatchedEnv* envs, Describer* describer, ActionChooser* chooser, RunnerOptions options);

  using NextGame = std::function<std::optional<GameRef>()>;
  using OnEpisode = std::function<absl::Status(protocol::Episode)>;
  // Plays games from `next` until it returns nullopt and every slot has finished, or until
  // `between_steps` returns false. `between_steps` (may be empty) runs before every batched
  // decision: the place to swap in new weights. An error of any callback ends the run.
  absl::Status Run(const NextGame& next, const OnEpisode& on_episode, const std::function<bool()>& between_steps = {});

  // The version stamped on steps from now on (episodes carry their oldest step's version).
  void set_policy_version(int64_t v) { policy_version_ = v; }
  int64_t env_steps() const { return env_steps_; }
  int64_t episodes() const { return episodes_; }
  uint64_t next_seq() const { return next_seq_; }

 private:
  struct Slot {
    bool active = false;
    env::EnvObservation obs;
    protocol::Episode episode;
    std::vector<std::string> history;
  };
  absl::Status StartEpisode(int slot, const GameRef& game);

  env::BatchedEnv* envs_;
  Describer* describer_;
  ActionChooser* chooser_;
  RunnerOptions options_;
  std::vector<Slot> slots_;
  int64_t policy_version_ = 0;
  int64_t env_steps_ = 0;
  int64_t episodes_ = 0;
  uint64_t next_seq_ = 0;
};

}  // namespace viper::agent
