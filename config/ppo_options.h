// PPO's hyperparameters (the run config's `learner.ppo:` section; METHOD.md defaults). Plain data,
// so the run config reads them without the training code.
#pragma once

#include <string>

namespace viper::config {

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

}  // namespace viper::config
