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
  // > 0: before the policy epochs, fit the value head alone for this many epochs on the batch's
  // returns, from the prompt features of the start-of-update pass (detached, so the extra epochs
  // cost only the small MLP, not the decoder). With ~20 episodes per update the joint loss's few
  // clipped steps leave the critic near a constant (explained variance ~0), so the advantages
  // of the next updates are bare returns. A fresh Adam each update: nothing extra to checkpoint.
  int value_fit_epochs = 0;
  double value_fit_learning_rate = 1e-3;
  // > 0: adds coef x KL(pi || pi_ref) over each step's candidates to the loss, pi_ref being the
  // policy the trainer was built with (a run's `init`, i.e. BC; a resumed run reloads it the
  // same way). A few noisy updates otherwise unlearn what BC got right on task types that the
  // sampled batch rarely wins. Costs a no-grad pass with the reference LoRA per update, and a
  // copy of the LoRA tensors.
  double reference_kl_coef = 0;
  // What GAE subtracts: "critic" (the value head's V(s), METHOD.md) or "task_mean": for each
  // episode a constant, the mean reward of the batch's *other* episodes of the same task type
  // (of all other episodes when it is the only one of its type), as group-relative methods
  // (GRPO, verl-agent) do per prompt. The critic still trains; only the advantages change. With
  // ~20 episodes per update the critic predicts new batches no better than a constant, and
  // success differs by task type (Cool ~0.9, Heat ~0.3 under BC): a shared baseline makes
  // every Cool win look good and every Heat loss look bad.
  std::string baseline = "critic";
};

struct PpoSample {
  const rl::StepRecord* step = nullptr;
  float advantage = 0;
  float ret = 0;  // GAE return: advantage + behaviour value
};

// GAE per episode; the last step is terminal (won, or capped as the paper counts it). V is each
// step's behaviour value, or with `baselines` (one per episode) that constant for all its steps.
std::vector<PpoSample> BuildPpoSamples(const std::vector<rl::Episode>& episodes, double gamma, double lambda,
                                       const std::vector<double>* baselines = nullptr);

// Per episode: the mean total reward of the other episodes of its task type, or of all other
// episodes when none shares it (0 for a lone episode). See PpoOptions::baseline.
std::vector<double> TaskMeanBaselines(const std::vector<rl::Episode>& episodes);

// 1 - Var(ret - V) / Var(ret) with V the behaviour values the samples carry; 0 for < 2 samples
// or returns without variance.
double ExplainedVariance(const std::vector<PpoSample>& samples);

struct PpoStats {
  // approx_kl: to the update's starting policy when target_kl > 0, else to the behaviour policy.
  double policy_loss = 0, value_loss = 0, entropy = 0, approx_kl = 0, clip_fraction = 0, grad_norm = 0;
  // 1 - Var(return - V_behaviour) / Var(return) over the batch: how well the critic the actors
  // used predicted these (unseen) returns. ~0 = no better than a constant.
  double explained_variance = 0;
  double value_fit_loss = 0;  // critic pre-fit: last epoch's mean loss (0 when off)
  double reference_kl = 0;    // mean KL(pi || pi_ref) over the applied minibatches (0 when off)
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
  // The critic pre-fit (PpoOptions::value_fit_epochs); returns the last epoch's mean loss.
  absl::StatusOr<double> FitValueHead(const torch::Tensor& features, const std::vector<PpoSample>& samples,
                                      uint64_t shuffle_seed);

  // Scores this rank's share of the samples (sample k belongs to rank k mod R within each block
  // of mb x R) in batches of up to mb, no grad, handing each output and its sample indices to
  // `use`. Summing what every rank wrote gives every rank all N.
  absl::Status ScoreRankShares(const std::vector<PpoSample>& samples, size_t mb,
                               const std::function<void(const models::ScoringOutput&, const torch::Tensor&)>& use) const;
  // Log-probs [N, K_max] of every sample's candidates under the reference LoRA (0 past K), all
  // ranks' shares summed. The live LoRA is swapped out and back.
  absl::StatusOr<torch::Tensor> ReferenceLogProbs(const std::vector<PpoSample>& samples, size_t mb);

  agent::Policy* policy_;
  PpoOptions options_;
  std::vector<torch::Tensor> reference_lora_;  // snapshot at construction when reference_kl_coef > 0
  int rank_, world_size_;
  std::function<void(torch::Tensor&)> all_reduce_;
  std::vector<torch::Tensor> params_;
  std::unique_ptr<torch::optim::Adam> optimizer_;
};

}  // namespace viper::learner
