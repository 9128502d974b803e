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
#include "config/ppo_options.h"
#include "protocol/episode.h"

namespace viper::learner {

using config::PpoOptions;


struct PpoSample {
  const protocol::StepRecord* step = nullptr;
  float advantage = 0;
  float ret = 0;  // GAE return: advantage + behaviour value
};

// GAE per episode; the last step is terminal (won, or capped as the paper counts it). V is each
// step's behaviour value, or with `baselines` (one per episode) that constant for all its steps.
std::vector<PpoSample> BuildPpoSamples(const std::vector<protocol::Episode>& episodes, double gamma, double lambda,
                                       const std::vector<double>* baselines = nullptr);

// Per episode: the mean total reward of the other episodes of its task type, or of all other
// episodes when none shares it (0 for a lone episode). See PpoOptions::baseline.
std::vector<double> TaskMeanBaselines(const std::vector<protocol::Episode>& episodes);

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

  absl::StatusOr<PpoStats> Update(const std::vector<protocol::Episode>& episodes, uint64_t shuffle_seed);

  torch::optim::Adam& optimizer() { return *optimizer_; }
  const std::vector<torch::Tensor>& parameters() const { return params_; }

 private:
  struct StartingPoint;  // what the policy says before the update's first step
  struct Share;          // this rank's part of one minibatch
  struct ShareLoss;      // the loss terms of a share, normalised by the whole minibatch

  // No-grad pass over all samples with the policy as it is now; see StartingPoint.
  absl::StatusOr<StartingPoint> ScoreStartingPolicy(const std::vector<PpoSample>& samples,
                                                    size_t mb) const;
  // The PPO epochs: shuffled minibatches until options_.epochs ran or the target KL stopped them.
  // Accumulates per-minibatch sums into `stats`.
  absl::Status RunEpochs(const std::vector<PpoSample>& samples, size_t mb, uint64_t shuffle_seed,
                         const torch::Tensor& start_logp, const torch::Tensor& reference_logp,
                         PpoStats* stats);
  // The samples of minibatch [start, end) of `order` this rank scores: position k - start belongs
  // to rank (k - start) mod R.
  Share ShareOf(const std::vector<PpoSample>& samples, const std::vector<size_t>& order,
                size_t start, size_t end) const;
  // Zeroes the gradients, then scores the share and back-propagates its loss (nothing for an
  // empty share).
  absl::StatusOr<ShareLoss> BackwardShare(const Share& share, double global_count,
                                          const torch::Tensor& start_logp,
                                          const torch::Tensor& reference_logp);
  // Sums the gradients across ranks in place.
  void AllReduceGradients();
  // The minibatch's stats terms (MinibatchTerm order): every rank's share terms summed.
  torch::Tensor MinibatchTerms(const ShareLoss& loss) const;
  // Clips the global grad norm, steps the optimiser and adds the minibatch to `stats`.
  void StepAndRecord(const torch::Tensor& terms, PpoStats* stats);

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
