#include "learner/bc_trainer.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <map>
#include <tuple>

#include "absl/strings/ascii.h"
#include "absl/strings/str_format.h"
#include "agent/episode_runner.h"
#include "agent/evaluation.h"
#include "common/file_io.h"
#include "common/random.h"
#include "common/status_macros.h"
#include "common/validation.h"
#include "nlohmann/json.hpp"

namespace viper::learner {

torch::Tensor LanguageModelNll(const models::LlamaModelImpl& model,
                               const models::ScoringOutput& out, const torch::Tensor& chosen) {
  TORCH_CHECK(out.prompt_states.defined(), "LanguageModelNll needs a shared-mode scoring output");
  const int64_t L = out.prompt_ids.size(1);
  torch::Tensor sum = torch::zeros({}, out.token_logprobs.options());
  torch::Tensor count =
      out.token_mask.gather(1, chosen.view({-1, 1, 1}).expand({-1, 1, out.token_mask.size(2)}))
          .sum()
          .to(torch::kFloat32);
  if (L > 1) {
    auto logits = model.Logits(out.prompt_states.narrow(1, 0, L - 1)).to(torch::kFloat32);
    auto targets = out.prompt_ids.narrow(1, 1, L - 1);
    auto mask = out.prompt_valid.narrow(1, 1, L - 1);
    auto lp = logits.gather(-1, targets.unsqueeze(-1)).squeeze(-1) - torch::logsumexp(logits, -1);
    sum = sum - lp.masked_fill(mask.logical_not(), 0.0).sum();
    count = count + mask.sum().to(torch::kFloat32);
  }
  auto action_lp = out.token_logprobs.gather(
      1, chosen.view({-1, 1, 1}).expand({-1, 1, out.token_logprobs.size(2)}));
  sum = sum - action_lp.sum();  // already 0 where masked
  return sum / count.clamp_min(1);
}

namespace {

struct BatchLoss {
  torch::Tensor nll;     // [B] -log pi(chosen)
  torch::Tensor hit;     // [B] argmax == chosen
  torch::Tensor lm_nll;  // scalar: mean next-token NLL over prompt + chosen action tokens
};

absl::StatusOr<BatchLoss> ChosenNll(const agent::Policy& policy,
                                    const std::vector<const protocol::StepRecord*>& batch, bool with_lm) {
  std::vector<agent::Decision> decisions;
  std::vector<int64_t> chosen;
  for (const auto* s : batch) {
    decisions.push_back(agent::DecisionOf(*s));
    chosen.push_back(s->chosen);
  }
  VIPER_ASSIGN_OR_RETURN(auto out, policy.Score(decisions));
  auto index = torch::tensor(chosen, torch::kInt64).to(out.log_probs.device());
  BatchLoss r;
  r.nll = -out.log_probs.gather(1, index.unsqueeze(1)).squeeze(1);
  r.hit = out.log_probs.argmax(1).eq(index);
  if (with_lm) r.lm_nll = LanguageModelNll(policy.scorer().model(), out, index);
  return r;
}

// The command's verb ("go", "take", "put", "heat", ...): accuracy per verb says which decisions
// the policy has not learned yet.
std::string Verb(const protocol::StepRecord& s) {
  if (s.chosen < 0 || s.chosen >= static_cast<int>(s.candidates.size())) return "?";
  const std::string& a = s.candidates[s.chosen];
  return a.substr(0, a.find(' '));
}

}  // namespace

absl::StatusOr<std::pair<double, double>> EvaluateNll(const agent::Policy& policy,
                                                      const std::vector<protocol::StepRecord>& steps,
                                                      int batch_size) {
  torch::NoGradGuard no_grad;
  double nll = 0, hits = 0;
  for (size_t i = 0; i < steps.size(); i += batch_size) {
    std::vector<const protocol::StepRecord*> batch;
    for (size_t k = i; k < std::min(steps.size(), i + batch_size); ++k) batch.push_back(&steps[k]);
    VIPER_ASSIGN_OR_RETURN(auto r, ChosenNll(policy, batch, /*with_lm=*/false));
    nll += r.nll.sum().item<double>();
    hits += r.hit.sum().item<double>();
  }
  return std::make_pair(nll / steps.size(), hits / steps.size());
}

namespace {

// What a decision adds to its batch's padded tensors: the candidate count, the longest candidate
// and the prompt, in words (the scorer pads [B, K, M] candidates and [B, L] prompts).
struct PaddedShape {
  size_t candidates = 0, candidate_words = 0, prompt_words = 0;
  auto Key() const { return std::tie(candidates, candidate_words, prompt_words); }
};

size_t Words(const std::string& s) { return std::count(s.begin(), s.end(), ' ') + 1; }

PaddedShape ShapeOf(const protocol::StepRecord& s) {
  PaddedShape shape;
  shape.candidates = s.candidates.size();
  for (const auto& c : s.candidates)
    shape.candidate_words = std::max(shape.candidate_words, Words(c));
  shape.prompt_words = Words(s.goal) + Words(s.description);
  for (const auto& a : s.past_actions) shape.prompt_words += Words(a);
  return shape;
}

}  // namespace

std::vector<std::vector<size_t>> EpochBatches(const std::vector<protocol::StepRecord>& steps,
                                              int batch_size, int length_group_batches, Rng* rng) {
  TORCH_CHECK(batch_size > 0, "EpochBatches needs a positive batch size");
  std::vector<size_t> order(steps.size());
  for (size_t i = 0; i < order.size(); ++i) order[i] = i;
  rng->Shuffle(order);
  const size_t batch = batch_size;
  if (length_group_batches > 0) {
    const size_t window = batch * length_group_batches;
    std::vector<PaddedShape> shapes;
    shapes.reserve(steps.size());
    for (const auto& s : steps) shapes.push_back(ShapeOf(s));
    for (size_t w = 0; w < order.size(); w += window) {
      // stable: equal shapes keep their shuffled order
      std::stable_sort(order.begin() + w, order.begin() + std::min(order.size(), w + window),
                       [&](size_t a, size_t b) { return shapes[a].Key() < shapes[b].Key(); });
    }
  }
  std::vector<std::vector<size_t>> batches;
  for (size_t i = 0; i < order.size(); i += batch)
    batches.emplace_back(order.begin() + i, order.begin() + std::min(order.size(), i + batch));
  if (length_group_batches > 0) rng->Shuffle(batches);
  return batches;
}

double BcLearningRate(const BcOptions& o, int64_t step, int64_t total_steps) {
  if (o.lr_schedule != "cosine") return o.learning_rate;
  constexpr int64_t kWarmup = 50;
  const double warm = std::min(1.0, static_cast<double>(step + 1) / kWarmup);
  const double frac =
      std::clamp(static_cast<double>(step) / std::max<int64_t>(1, total_steps), 0.0, 1.0);
  return o.learning_rate * warm * 0.5 * (1.0 + std::cos(M_PI * frac));
}

absl::Status ValidateBcOptions(const BcOptions& o) {
  auto bad = [](const std::string& what) { return absl::InvalidArgumentError(what); };
  if (o.epochs < 1) return bad("BC needs at least 1 epoch");
  if (o.batch_size < 1) return bad("BC batch size must be at least 1");
  if (!IsFinitePositive(o.learning_rate))
    return bad("BC learning rate must be a finite number > 0");
  if (o.lr_schedule != "constant" && o.lr_schedule != "cosine")
    return bad("BC learning-rate schedule must be constant or cosine, not \"" + o.lr_schedule + "\"");
  if (o.length_group_batches < 0) return bad("BC length grouping must be 0 (off) or a number of batches");
  if (!IsFiniteNonNegative(o.minutes)) return bad("BC minutes must be a finite number >= 0 (0 = no limit)");
  if (!IsFiniteNonNegative(o.lm_weight)) return bad("BC LM weight must be a finite number >= 0");
  if (o.eval_games < 0) return bad("BC eval games must be >= 0 (0 = all)");
  return absl::OkStatus();
}

absl::StatusOr<BcResult> TrainBehaviourCloning(agent::Policy* policy, const Demonstrations& demos,
                                               const BcOptions& o) {
  VIPER_RETURN_IF_ERROR(ValidateBcOptions(o));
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
  const size_t decisions = demos.steps.size();
  const int64_t steps_per_epoch =
      (static_cast<int64_t>(decisions) + o.batch_size - 1) / o.batch_size;
  const int64_t total_steps = steps_per_epoch * o.epochs;
  int64_t step = 0;
  BcResult result;
  result.best_dir = (std::filesystem::path(o.out_dir) / "best").string();
  nlohmann::json log = nlohmann::json::array();
  for (int epoch = 0; epoch < o.epochs; ++epoch) {
    if (o.minutes > 0 && minutes() > o.minutes) break;
    const auto batches = EpochBatches(demos.steps, o.batch_size, o.length_group_batches, &rng);
    policy->SetTraining(true);
    double loss_sum = 0, lm_sum = 0;
    std::map<std::string, std::pair<int, int>> by_verb;  // verb -> (hits, decisions)
    for (const auto& indices : batches) {
      std::vector<const protocol::StepRecord*> batch;
      for (size_t k : indices) batch.push_back(&demos.steps[k]);
      VIPER_ASSIGN_OR_RETURN(auto r, ChosenNll(*policy, batch, o.lm_weight > 0));
      auto loss = r.nll.mean();
      if (o.lm_weight > 0) {
        lm_sum += r.lm_nll.item<double>() * batch.size();
        loss = loss + o.lm_weight * r.lm_nll;
      }
      static_cast<torch::optim::AdamOptions&>(opt.param_groups()[0].options())
          .lr(BcLearningRate(o, step++, total_steps));
      opt.zero_grad();
      loss.backward();
      torch::nn::utils::clip_grad_norm_(params, 1.0);
      opt.step();
      loss_sum += r.nll.sum().item<double>();
      const torch::Tensor hits = r.hit.to(torch::kCPU).contiguous();
      const bool* hit = hits.data_ptr<bool>();
      for (size_t k = 0; k < batch.size(); ++k) {
        auto& tally = by_verb[Verb(*batch[k])];
        tally.first += hit[k];
        ++tally.second;
      }
    }
    policy->SetTraining(false);
    int hit_total = 0;
    for (const auto& [verb, tally] : by_verb) hit_total += tally.first;
    const double loss = loss_sum / decisions, acc = static_cast<double>(hit_total) / decisions;
    nlohmann::json verb_json = nlohmann::json::object();
    std::string verb_line;
    for (const auto& [verb, tally] : by_verb) {
      const double verb_acc = static_cast<double>(tally.first) / tally.second;
      verb_json[verb] = {{"accuracy", verb_acc}, {"decisions", tally.second}};
      absl::StrAppendFormat(&verb_line, " %s %.2f", verb, verb_acc);
    }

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
                   {"lm_nll", lm_sum / decisions},
                   {"train_accuracy_by_verb", verb_json},
                   {"valid_seen_success", success},
                   {"valid_seen", table.ToJson()},
                   {"minutes", minutes()}});
    say(absl::StrFormat(
        "bc: epoch %d  loss %.3f  train acc %.3f (%s)  valid_seen success %.3f%s  (%.1f min)",
        epoch, loss, acc, absl::StripLeadingAsciiWhitespace(verb_line), success,
        best ? "  best" : "", minutes()));
  }
  if (result.best_epoch < 0)
    return absl::DeadlineExceededError("BC ran no epoch within its time budget");
  VIPER_RETURN_IF_ERROR(WriteFileAtomically(
      (std::filesystem::path(o.out_dir) / "bc_log.json").string(), log.dump(1)));
  return result;
}

}  // namespace viper::learner
