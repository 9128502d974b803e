#include "learner/bc_trainer.h"

#include <chrono>
#include <filesystem>

#include "absl/strings/str_format.h"
#include "agent/evaluation.h"
#include "common/file_io.h"
#include "common/random.h"
#include "common/status_macros.h"
#include "nlohmann/json.hpp"

namespace viper::learner {

namespace {

agent::Decision ToDecision(const rl::StepRecord& s) {
  return {s.goal, s.description, s.past_actions, s.candidates};
}

// -log pi(chosen) per row and whether the argmax is the chosen one.
absl::StatusOr<std::pair<torch::Tensor, torch::Tensor>> ChosenNll(
    const agent::Policy& policy, const std::vector<const rl::StepRecord*>& batch) {
  std::vector<agent::Decision> decisions;
  std::vector<int64_t> chosen;
  for (const auto* s : batch) {
    decisions.push_back(ToDecision(*s));
    chosen.push_back(s->chosen);
  }
  VIPER_ASSIGN_OR_RETURN(auto out, policy.Score(decisions));
  auto index = torch::tensor(chosen, torch::kInt64).to(out.log_probs.device()).unsqueeze(1);
  auto nll = -out.log_probs.gather(1, index).squeeze(1);
  auto hit = out.log_probs.argmax(1).eq(index.squeeze(1));
  return std::make_pair(nll, hit);
}

}  // namespace

absl::StatusOr<std::pair<double, double>> EvaluateNll(const agent::Policy& policy,
                                                      const std::vector<rl::StepRecord>& steps,
                                                      int batch_size) {
  torch::NoGradGuard no_grad;
  double nll = 0, hits = 0;
  for (size_t i = 0; i < steps.size(); i += batch_size) {
    std::vector<const rl::StepRecord*> batch;
    for (size_t k = i; k < std::min(steps.size(), i + batch_size); ++k) batch.push_back(&steps[k]);
    VIPER_ASSIGN_OR_RETURN(auto r, ChosenNll(policy, batch));
    nll += r.first.sum().item<double>();
    hits += r.second.sum().item<double>();
  }
  return std::make_pair(nll / steps.size(), hits / steps.size());
}

absl::StatusOr<BcResult> TrainBehaviourCloning(agent::Policy* policy, const Demonstrations& demos,
                                               const BcOptions& o) {
  auto say = [&](const std::string& s) {
    if (o.progress) o.progress(s);
  };
  if (o.eval_describer == nullptr)
    return absl::InvalidArgumentError("BC needs a describer for validation");
  const auto t0 = std::chrono::steady_clock::now();
  auto minutes = [&] {
    return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count() / 60;
  };

  policy->SetBaseTrainable(o.train_base);
  std::vector<torch::Tensor> params;
  for (auto& p : policy->Parameters(o.train_base))
    if (p.requires_grad()) params.push_back(p);
  torch::optim::Adam opt(params, torch::optim::AdamOptions(o.learning_rate));
  Rng rng(o.seed);
  std::vector<size_t> order(demos.steps.size());
  for (size_t i = 0; i < order.size(); ++i) order[i] = i;

  BcResult result;
  result.best_dir = (std::filesystem::path(o.out_dir) / "best").string();
  nlohmann::json log = nlohmann::json::array();
  for (int epoch = 0; epoch < o.epochs; ++epoch) {
    if (o.minutes > 0 && minutes() > o.minutes) break;
    rng.Shuffle(order);
    policy->SetTraining(true);
    double loss_sum = 0, hit_sum = 0;
    for (size_t i = 0; i < order.size(); i += o.batch_size) {
      std::vector<const rl::StepRecord*> batch;
      for (size_t k = i; k < std::min(order.size(), i + o.batch_size); ++k)
        batch.push_back(&demos.steps[order[k]]);
      VIPER_ASSIGN_OR_RETURN(auto r, ChosenNll(*policy, batch));
      auto loss = r.first.mean();
      opt.zero_grad();
      loss.backward();
      torch::nn::utils::clip_grad_norm_(params, 1.0);
      opt.step();
      loss_sum += loss.item<double>() * batch.size();
      hit_sum += r.second.sum().item<double>();
    }
    policy->SetTraining(false);
    const double loss = loss_sum / order.size(), acc = hit_sum / order.size();

    agent::EvaluationOptions eo;
    eo.split = env::Split::kValidSeen;
    eo.max_games = o.eval_games;
    eo.num_envs = o.eval_envs;
    eo.env = o.env;
    agent::PolicyChooser chooser(policy, /*greedy=*/true, o.seed);
    VIPER_ASSIGN_OR_RETURN(auto table, agent::Evaluate(eo, o.eval_describer, &chooser));
    const double success = table.average_success();
    result.epoch_loss.push_back(loss);
    result.epoch_accuracy.push_back(acc);
    result.epoch_success.push_back(success);
    const bool best = success > result.best_success;
    if (best) {
      result.best_success = success;
      result.best_epoch = epoch;
      if (o.train_base) VIPER_RETURN_IF_ERROR(policy->SaveBase(result.best_dir));
      VIPER_RETURN_IF_ERROR(policy->SaveAdapter(result.best_dir));
    }
    log.push_back({{"epoch", epoch},
                   {"loss", loss},
                   {"train_accuracy", acc},
                   {"valid_seen_success", success},
                   {"valid_seen", table.ToJson()},
                   {"minutes", minutes()}});
    say(absl::StrFormat(
        "bc: epoch %d  loss %.3f  train acc %.3f  valid_seen success %.3f%s  (%.1f min)", epoch,
        loss, acc, success, best ? "  best" : "", minutes()));
  }
  if (result.best_epoch < 0)
    return absl::DeadlineExceededError("BC ran no epoch within its time budget");
  VIPER_RETURN_IF_ERROR(WriteFileAtomically(
      (std::filesystem::path(o.out_dir) / "bc_log.json").string(), log.dump(1)));
  return result;
}

}  // namespace viper::learner
