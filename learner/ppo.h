// PPO on the policy's LoRA + value head (METHOD.md defaults): GAE over each episode with the
// behaviour values, clipped ratio objective, value loss, entropy bonus over the candidates,
// several epochs of shuffled minibatches, global grad-norm clip. Data-parallel: every rank sees
// the same batch and the same minibatch order, computes the loss of its share of each minibatch
// (normalised by the whole minibatch), and `all_reduce` sums the gradients, so R ranks make the
// same update as one.
#pragma once

#include <functional>
#include <vector>

#include <torch/torch.h>

#include "absl/status/statusor.h"
#include "agent/policy.h"
#include "learner/episode.h"

namespace viper::learner {

struct PpoOptions {
  int epochs = 4;
  int minibatch_size = 250;
  double clip = 0.2;
  double entropy_coef = 0.01;
  double value_coef = 0.5;
  double max_grad_norm = 0.5;
  double gamma = 0.99;
  double lambda = 0.99;
  double learning_rate = 1e-4;
  bool normalise_advantages = true;
  // > 0: stop this update's remaining minibatches once a minibatch's approx-KL to the policy as
  // it was when the update began exceeds 1.5 x target_kl (that minibatch is not applied), as
  // Stable-Baselines3 does. The reference is the update's starting policy, not the behaviour
  // policy: with max_policy_lag 1 half the batch comes from the previous version, whose KL to
  // the behaviour is the last update's step, and would stop this one before it starts. Costs one
  // extra no-grad scoring pass over the batch. With few episodes per update a noisy batch
  // otherwise drags a good BC policy far away.
  double target_kl = 0;
};

struct PpoSample {
  const rl::StepRecord* step = nullptr;
  float advantage = 0;
  float ret = 0;  // GAE return: advantage + behaviour value
};

// GAE per episode; the last step is terminal (won, or capped as the paper counts it).
std::vector<PpoSample> BuildPpoSamples(const std::vector<rl::Episode>& episodes, double gamma, double lambda);

struct PpoStats {
  // approx_kl: to the update's starting policy when target_kl > 0, else to the behaviour policy.
  double policy_loss = 0, value_loss = 0, entropy = 0, approx_kl = 0, clip_fraction = 0, grad_norm = 0;
  int64_t samples = 0;
  int minibatches = 0;        // minibatches applied
  bool stopped_early = false;  // target_kl reached before all epochs ran
};

class PpoTrainer {
 public:
  // `all_reduce` (empty for one rank) sums a flat float tensor across ranks in place.
  PpoTrainer(agent::Policy* policy, PpoOptions options, int rank = 0, int world_size = 1,
             std::function<void(torch::Tensor&)> all_reduce = {});

  absl::StatusOr<PpoStats> Update(const std::vector<rl::Episode>& episodes, uint64_t shuffle_seed);

  torch::optim::Adam& optimizer() { return *optimizer_; }
  const std::vector<torch::Tensor>& parameters() const { return params_; }

 private:
  agent::Policy* policy_;
  PpoOptions options_;
  int rank_, world_size_;
  std::function<void(torch::Tensor&)> all_reduce_;
  std::vector<torch::Tensor> params_;
  std::unique_ptr<torch::optim::Adam> optimizer_;
};

}  // namespace viper::learner
