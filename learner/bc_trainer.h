// Behavioural cloning (METHOD.md): L = -mean log pi(a_expert | prompt) over the softmax of the
// candidates' scores; after every epoch the greedy policy plays valid_seen games and the best
// epoch's weights are kept.
#pragma once

#include <functional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "agent/describer.h"
#include "agent/policy.h"
#include "common/random.h"
#include "env/env_options.h"
#include "learner/demonstrations.h"

namespace viper::learner {

struct BcOptions {
  std::string out_dir;  // <out>/best: base (when trained) + adapter + value head; bc_log.json
  int epochs = 8;
  double minutes = 0;  // > 0: stop starting epochs after this many minutes
  int batch_size = 16;
  double learning_rate = 1e-3;
  // "cosine": 50 steps of linear warm-up, then a cosine decay to 0 over `epochs` (a run cut short
  // by `minutes` stops partway down), or "constant". On the quickstart's demonstrations, 5 epochs
  // at 3e-3: train accuracy 0.82 constant, 0.93 cosine.
  std::string lr_schedule = "cosine";
  // > 0: each epoch's shuffled order is cut into windows of this many batches, each window sorted
  // by its decisions' padded shape (candidates, candidate words, prompt words) before it is cut
  // into batches, and the batches are shuffled. Batches then pad little (the scorer pads every
  // decision of a batch to its largest), and the epoch still visits every decision once in a
  // random order of batches. 0: plain shuffled batches.
  int length_group_batches = 0;
  // Also train the base weights: only for the embedded random base, which has no pretraining to
  // keep. With a real checkpoint BC trains LoRA + value head as the paper does.
  bool train_base = false;
  // > 0: add this weight x the next-token NLL of the prompts and expert actions to the loss (the
  // embedded base has no pretraining; the prompt's past actions are the expert's earlier choices).
  double lm_weight = 0;
  int eval_games = 60;  // valid_seen games per epoch (0 = all 140)
  int eval_envs = 8;
  agent::Describer* eval_describer = nullptr;  // how the validation episodes are described
  env::EnvOptions env;
  uint64_t seed = 1;
  std::function<void(const std::string&)> progress;
};

struct BcResult {
  int best_epoch = -1;
  double best_success = -1;
  std::vector<double> epoch_loss, epoch_accuracy, epoch_success;
  std::string best_dir;
};

// One epoch's batches of indices into `steps` (see BcOptions::length_group_batches): a permutation
// of 0..steps.size()-1 cut into batches of at most `batch_size`.
std::vector<std::vector<size_t>> EpochBatches(const std::vector<protocol::StepRecord>& steps,
                                              int batch_size, int length_group_batches, Rng* rng);

// The learning rate of step `step` (0-based) of `total_steps` under options.lr_schedule.
double BcLearningRate(const BcOptions& options, int64_t step, int64_t total_steps);

// InvalidArgument naming the first bad field: epochs, batch size, learning rate, schedule, length
// grouping, minutes, LM weight, eval games. TrainBehaviourCloning checks it too; the CLI calls it
// before loading anything.
absl::Status ValidateBcOptions(const BcOptions& options);

absl::StatusOr<BcResult> TrainBehaviourCloning(agent::Policy* policy, const Demonstrations& demos,
                                               const BcOptions& options);

// Mean next-token NLL over every prompt token after the first and every token of the chosen
// action, from a shared-mode scoring pass (`chosen` [B] int64): the same number a language model
// run over each prompt + chosen action as one sequence gives. The prompt's past actions are the
// expert's own earlier choices, so in BC this is dense extra supervision for a base that had no
// language-model pretraining.
torch::Tensor LanguageModelNll(const models::LlamaModelImpl& model,
                               const models::ScoringOutput& out, const torch::Tensor& chosen);

// Mean -log pi(chosen) and accuracy (argmax == chosen) of `steps` under `policy`, no gradients.
absl::StatusOr<std::pair<double, double>> EvaluateNll(const agent::Policy& policy,
                                                      const std::vector<protocol::StepRecord>& steps,
                                                      int batch_size);

}  // namespace viper::learner
