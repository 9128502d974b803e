#include "learner/ppo.h"

#include <cmath>
#include <map>
#include <string>

#include "absl/strings/str_cat.h"
#include "agent/episode_runner.h"
#include "common/random.h"
#include "common/status_macros.h"

namespace viper::learner {

std::vector<PpoSample> BuildPpoSamples(const std::vector<protocol::Episode>& episodes, double gamma,
                                       double lambda, const std::vector<double>* baselines) {
  std::vector<PpoSample> out;
  for (size_t ei = 0; ei < episodes.size(); ++ei) {
    const protocol::Episode& e = episodes[ei];
    auto value = [&](size_t i) {
      return baselines ? (*baselines)[ei] : static_cast<double>(e.steps[i].value);
    };
    const size_t n = e.steps.size();
    std::vector<PpoSample> samples(n);
    double gae = 0;
    for (size_t i = n; i-- > 0;) {
      const protocol::StepRecord& s = e.steps[i];
      const double next_value = i + 1 < n ? value(i + 1) : 0.0;
      const double delta = s.reward + gamma * next_value - value(i);
      gae = delta + gamma * lambda * gae;
      samples[i] = {&s, static_cast<float>(gae), static_cast<float>(gae + value(i))};
    }
    out.insert(out.end(), samples.begin(), samples.end());
  }
  return out;
}

std::vector<double> TaskMeanBaselines(const std::vector<protocol::Episode>& episodes) {
  std::map<std::string, std::pair<double, int>> by_task;  // reward sum, episodes
  double all_sum = 0;
  std::vector<double> total(episodes.size(), 0.0);
  for (size_t i = 0; i < episodes.size(); ++i) {
    for (const auto& s : episodes[i].steps) total[i] += s.reward;
    auto& t = by_task[episodes[i].task_type];
    t.first += total[i];
    ++t.second;
    all_sum += total[i];
  }
  std::vector<double> out(episodes.size(), 0.0);
  const int all_n = static_cast<int>(episodes.size());
  for (size_t i = 0; i < episodes.size(); ++i) {
    const auto& [sum, n] = by_task[episodes[i].task_type];
    if (n > 1) {
      out[i] = (sum - total[i]) / (n - 1);
    } else if (all_n > 1) {
      out[i] = (all_sum - total[i]) / (all_n - 1);
    }
  }
  return out;
}

double ExplainedVariance(const std::vector<PpoSample>& samples) {
  if (samples.size() < 2) return 0;
  double mean_ret = 0, mean_err = 0;
  for (const auto& s : samples) {
    mean_ret += s.ret;
    mean_err += s.ret - s.step->value;
  }
  mean_ret /= samples.size();
  mean_err /= samples.size();
  double var_ret = 0, var_err = 0;
  for (const auto& s : samples) {
    var_ret += (s.ret - mean_ret) * (s.ret - mean_ret);
    const double e = s.ret - s.step->value - mean_err;
    var_err += e * e;
  }
  return var_ret > 0 ? 1 - var_err / var_ret : 0;
}

absl::StatusOr<double> PpoTrainer::FitValueHead(const torch::Tensor& features,
                                                const std::vector<PpoSample>& samples,
                                                uint64_t shuffle_seed) {
  // Every rank runs the same fit on the same all-reduced features, so they stay identical
  // without exchanging gradients.
  models::ValueHead head = policy_->value_head();
  if (!head)
    return absl::FailedPreconditionError("PPO critic pre-fit: the policy has no value head");
  std::vector<float> returns;
  for (const auto& s : samples) returns.push_back(s.ret);
  auto param = head->parameters();
  auto dtype = param.front().dtype();
  auto device = param.front().device();
  auto x = features.to(device, dtype);
  auto y = torch::tensor(returns).to(device, torch::kFloat32);
  torch::optim::Adam fit(param, torch::optim::AdamOptions(options_.value_fit_learning_rate));
  Rng rng(shuffle_seed ^ 0x9e3779b97f4a7c15ull);
  std::vector<int64_t> order(samples.size());
  for (size_t i = 0; i < order.size(); ++i) order[i] = static_cast<int64_t>(i);
  const size_t mb = std::max(1, options_.minibatch_size);
  double epoch_loss = 0;
  for (int epoch = 0; epoch < options_.value_fit_epochs; ++epoch) {
    rng.Shuffle(order);
    epoch_loss = 0;
    for (size_t start = 0; start < order.size(); start += mb) {
      const size_t end = std::min(order.size(), start + mb);
      auto idx = torch::tensor(std::vector<int64_t>(order.begin() + start, order.begin() + end),
                               torch::kInt64)
                     .to(device);
      fit.zero_grad();
      auto pred = head->forward(x.index_select(0, idx)).to(torch::kFloat32);
      auto loss = 0.5 * (pred - y.index_select(0, idx)).pow(2).mean();
      loss.backward();
      torch::nn::utils::clip_grad_norm_(param, options_.max_grad_norm);
      fit.step();
      epoch_loss += loss.item<double>() * (end - start);
    }
    epoch_loss /= order.size();
  }
  // The pre-fit's gradients must not leak into the first PPO minibatch.
  for (auto& p : param)
    if (p.grad().defined()) p.mutable_grad().zero_();
  return epoch_loss;
}

PpoTrainer::PpoTrainer(agent::Policy* policy, PpoOptions options, int rank, int world_size,
                       std::function<void(torch::Tensor&)> all_reduce)
    : policy_(policy),
      options_(options),
      rank_(rank),
      world_size_(world_size),
      all_reduce_(std::move(all_reduce)) {
  for (auto& p : policy_->Parameters(/*include_base=*/false))
    if (p.requires_grad()) params_.push_back(p);
  optimizer_ = std::make_unique<torch::optim::Adam>(
      params_, torch::optim::AdamOptions(options_.learning_rate));
  if (options_.reference_kl_coef > 0) {
    for (const auto& [name, t] : policy_->model().LoraTensors())
      reference_lora_.push_back(t.detach().clone());
  }
}

absl::Status PpoTrainer::ScoreRankShares(
    const std::vector<PpoSample>& samples, size_t mb,
    const std::function<void(const models::ScoringOutput&, const torch::Tensor&)>& use) const {
  for (size_t start = 0; start < samples.size(); start += mb * world_size_) {
    std::vector<agent::Decision> decisions;
    std::vector<int64_t> rows;
    for (size_t k = start + rank_; k < std::min(samples.size(), start + mb * world_size_);
         k += world_size_) {
      decisions.push_back(agent::DecisionOf(*samples[k].step));
      rows.push_back(static_cast<int64_t>(k));
    }
    if (decisions.empty()) continue;
    VIPER_ASSIGN_OR_RETURN(auto out, policy_->Score(decisions));
    use(out, torch::tensor(rows, torch::kInt64));
  }
  return absl::OkStatus();
}

absl::StatusOr<torch::Tensor> PpoTrainer::ReferenceLogProbs(const std::vector<PpoSample>& samples,
                                                            size_t mb) {
  torch::NoGradGuard ng;
  auto live = policy_->model().LoraTensors();
  if (live.size() != reference_lora_.size()) {
    return absl::FailedPreconditionError(
        "PPO reference KL: the policy's LoRA tensors changed since the trainer was built");
  }
  std::vector<torch::Tensor> saved;
  for (size_t i = 0; i < live.size(); ++i) {
    saved.push_back(live[i].second.detach().clone());
    live[i].second.copy_(reference_lora_[i]);
  }
  size_t k_max = 0;
  for (const auto& s : samples) k_max = std::max(k_max, s.step->candidates.size());
  auto ref = torch::zeros({static_cast<int64_t>(samples.size()), static_cast<int64_t>(k_max)});
  const absl::Status status = ScoreRankShares(
      samples, mb, [&](const models::ScoringOutput& out, const torch::Tensor& rows) {
        auto lp = torch::where(out.candidate_mask, out.log_probs, torch::zeros_like(out.log_probs))
                      .to(torch::kCPU, torch::kFloat32);
        ref.index_copy_(
            0, rows,
            torch::nn::functional::pad(lp, torch::nn::functional::PadFuncOptions(
                                               {0, static_cast<int64_t>(k_max) - lp.size(1)})));
      });
  // Put the live weights back before anything else can fail or score.
  for (size_t i = 0; i < live.size(); ++i) live[i].second.copy_(saved[i]);
  VIPER_RETURN_IF_ERROR(status);
  if (all_reduce_) all_reduce_(ref);
  return ref;
}

namespace {

// Index of each stat in the tensor PpoTrainer::MinibatchTerms sums across ranks.
enum MinibatchTerm : int64_t {
  kPolicyLossTerm,
  kValueLossTerm,
  kEntropyTerm,
  kApproxKlTerm,
  kClipFractionTerm,
  kReferenceKlTerm,
};

// Zero mean and unit (sample) standard deviation over the batch.
void NormaliseAdvantages(std::vector<PpoSample>* samples) {
  double mean = 0, sq = 0;
  for (const auto& s : *samples) mean += s.advantage;
  mean /= samples->size();
  for (const auto& s : *samples) sq += (s.advantage - mean) * (s.advantage - mean);
  const double stdev = std::sqrt(sq / (samples->size() - 1)) + 1e-8;
  for (auto& s : *samples) s.advantage = static_cast<float>((s.advantage - mean) / stdev);
}

// The batch's samples: GAE against the baseline PpoOptions::baseline names, advantages
// normalised if asked. Also sets `explained_variance`.
absl::StatusOr<std::vector<PpoSample>> PrepareSamples(
    const std::vector<protocol::Episode>& episodes, const PpoOptions& options,
    double* explained_variance) {
  std::vector<double> baselines;
  if (options.baseline == "task_mean") {
    baselines = TaskMeanBaselines(episodes);
  } else if (options.baseline != "critic") {
    return absl::InvalidArgumentError(
        absl::StrCat("PPO baseline \"", options.baseline, "\": expected critic or task_mean"));
  }
  std::vector<PpoSample> samples = BuildPpoSamples(episodes, options.gamma, options.lambda,
                                                   baselines.empty() ? nullptr : &baselines);
  if (samples.empty()) return absl::InvalidArgumentError("PPO update without samples");
  // Always of the critic the actors used, whatever the advantages subtract.
  *explained_variance = ExplainedVariance(
      baselines.empty() ? samples : BuildPpoSamples(episodes, options.gamma, options.lambda));
  if (options.normalise_advantages && samples.size() > 1) NormaliseAdvantages(&samples);
  return samples;
}

// Turns the per-minibatch sums into means.
void AverageStats(int64_t samples, PpoStats* stats) {
  const double m = std::max(1, stats->minibatches);
  stats->policy_loss /= m;
  stats->value_loss /= m;
  stats->entropy /= m;
  stats->approx_kl /= m;
  stats->clip_fraction /= m;
  stats->reference_kl /= m;
  stats->grad_norm /= m;
  stats->samples = samples;
}

}  // namespace

struct PpoTrainer::StartingPoint {
  torch::Tensor logp;      // [N] the chosen actions' log-probs: the reference of the KL early stop
  torch::Tensor features;  // [N, H] prompt features, the critic pre-fit's input (when it runs)
};

struct PpoTrainer::Share {
  std::vector<agent::Decision> decisions;
  std::vector<int64_t> chosen;
  std::vector<float> old_logp, adv, ret;
  std::vector<int64_t> rows;  // sample indices
};

// Zero tensors stand for an empty share, so every rank adds something to the sums.
struct PpoTrainer::ShareLoss {
  torch::Tensor policy = torch::zeros({}), value = torch::zeros({}), entropy = torch::zeros({});
  torch::Tensor reference_kl = torch::zeros({});
  double kl = 0, clipped = 0;
};

absl::StatusOr<PpoStats> PpoTrainer::Update(const std::vector<protocol::Episode>& episodes,
                                            uint64_t shuffle_seed) {
  PpoStats stats;
  VIPER_ASSIGN_OR_RETURN(std::vector<PpoSample> samples,
                         PrepareSamples(episodes, options_, &stats.explained_variance));
  // Dropout would make the ratio differ from 1 on the first minibatch for no reason.
  policy_->SetTraining(false);
  const size_t mb = std::max(1, options_.minibatch_size);
  StartingPoint start;
  if (options_.target_kl > 0 || options_.value_fit_epochs > 0) {
    VIPER_ASSIGN_OR_RETURN(start, ScoreStartingPolicy(samples, mb));
  }
  if (options_.value_fit_epochs > 0) {
    VIPER_ASSIGN_OR_RETURN(stats.value_fit_loss,
                           FitValueHead(start.features, samples, shuffle_seed));
  }
  torch::Tensor reference_logp;
  if (options_.reference_kl_coef > 0) {
    VIPER_ASSIGN_OR_RETURN(reference_logp, ReferenceLogProbs(samples, mb));
  }
  VIPER_RETURN_IF_ERROR(RunEpochs(samples, mb, shuffle_seed, start.logp, reference_logp, &stats));
  AverageStats(static_cast<int64_t>(samples.size()), &stats);
  return stats;
}

absl::StatusOr<PpoTrainer::StartingPoint> PpoTrainer::ScoreStartingPolicy(
    const std::vector<PpoSample>& samples, size_t mb) const {
  // Before any step, so the KL stop and the pre-fit see the policy the update starts from. Each
  // rank scores its share; the sum gives every rank all of them.
  torch::NoGradGuard ng;
  const int64_t n = static_cast<int64_t>(samples.size());
  StartingPoint start;
  start.logp = torch::zeros({n});
  VIPER_RETURN_IF_ERROR(ScoreRankShares(
      samples, mb, [&](const models::ScoringOutput& out, const torch::Tensor& rows) {
        auto lp = out.log_probs.to(torch::kCPU, torch::kFloat32);
        std::vector<int64_t> chosen;
        const int64_t* row = rows.data_ptr<int64_t>();
        for (int64_t j = 0; j < rows.size(0); ++j) chosen.push_back(samples[row[j]].step->chosen);
        start.logp.index_copy_(
            0, rows, lp.gather(1, torch::tensor(chosen, torch::kInt64).unsqueeze(1)).squeeze(1));
        if (options_.value_fit_epochs > 0) {
          auto h = out.prompt_hidden.to(torch::kCPU, torch::kFloat32);
          if (!start.features.defined()) start.features = torch::zeros({n, h.size(1)});
          start.features.index_copy_(0, rows, h);
        }
      }));
  if (all_reduce_) all_reduce_(start.logp);
  if (options_.value_fit_epochs > 0) {
    // A rank with no share this batch still needs the right width for the sum.
    if (!start.features.defined()) {
      start.features = torch::zeros({n, policy_->model().hidden_size()});
    }
    if (all_reduce_) all_reduce_(start.features);
  }
  return start;
}

absl::Status PpoTrainer::RunEpochs(const std::vector<PpoSample>& samples, size_t mb,
                                   uint64_t shuffle_seed, const torch::Tensor& start_logp,
                                   const torch::Tensor& reference_logp, PpoStats* stats) {
  // The same seed on every rank gives every rank the same minibatch order.
  Rng rng(shuffle_seed);
  std::vector<size_t> order(samples.size());
  for (size_t i = 0; i < order.size(); ++i) order[i] = i;
  for (int epoch = 0; epoch < options_.epochs && !stats->stopped_early; ++epoch) {
    rng.Shuffle(order);
    for (size_t start = 0; start < order.size(); start += mb) {
      const size_t end = std::min(order.size(), start + mb);
      const double global_count = static_cast<double>(end - start);
      const Share share = ShareOf(samples, order, start, end);
      VIPER_ASSIGN_OR_RETURN(const ShareLoss loss,
                             BackwardShare(share, global_count, start_logp, reference_logp));
      AllReduceGradients();
      const torch::Tensor terms = MinibatchTerms(loss);
      // Every rank sees the same summed KL, so all stop at the same minibatch.
      if (options_.target_kl > 0 &&
          terms[kApproxKlTerm].item<double>() > 1.5 * options_.target_kl) {
        optimizer_->zero_grad();
        stats->stopped_early = true;
        break;
      }
      StepAndRecord(terms, stats);
    }
  }
  return absl::OkStatus();
}

PpoTrainer::Share PpoTrainer::ShareOf(const std::vector<PpoSample>& samples,
                                      const std::vector<size_t>& order, size_t start,
                                      size_t end) const {
  Share share;
  for (size_t k = start; k < end; ++k) {
    if (static_cast<int>((k - start) % world_size_) != rank_) continue;
    const PpoSample& s = samples[order[k]];
    share.decisions.push_back(agent::DecisionOf(*s.step));
    share.chosen.push_back(s.step->chosen);
    share.old_logp.push_back(s.step->behaviour_logp);
    share.adv.push_back(s.advantage);
    share.ret.push_back(s.ret);
    share.rows.push_back(static_cast<int64_t>(order[k]));
  }
  return share;
}

absl::StatusOr<PpoTrainer::ShareLoss> PpoTrainer::BackwardShare(
    const Share& share, double global_count, const torch::Tensor& start_logp,
    const torch::Tensor& reference_logp) {
  optimizer_->zero_grad();
  ShareLoss loss;
  if (share.decisions.empty()) return loss;
  VIPER_ASSIGN_OR_RETURN(auto out, policy_->Score(share.decisions));
  auto idx = torch::tensor(share.chosen, torch::kInt64).unsqueeze(1);
  auto logp = out.log_probs.gather(1, idx).squeeze(1);
  auto old = torch::tensor(share.old_logp);
  auto a = torch::tensor(share.adv);
  auto ratio = torch::exp(logp - old);
  auto surrogate =
      torch::min(ratio * a, torch::clamp(ratio, 1 - options_.clip, 1 + options_.clip) * a);
  loss.policy = -surrogate.sum() / global_count;
  loss.value = 0.5 * (out.values - torch::tensor(share.ret)).pow(2).sum() / global_count;
  // Padding candidates have log pi = -inf; keep them out of the graph so no 0 * inf appears.
  auto safe_logp =
      torch::where(out.candidate_mask, out.log_probs, torch::zeros_like(out.log_probs));
  auto plogp =
      torch::where(out.candidate_mask, safe_logp.exp() * safe_logp, torch::zeros_like(safe_logp));
  loss.entropy = -plogp.sum() / global_count;
  auto objective =
      loss.policy + options_.value_coef * loss.value - options_.entropy_coef * loss.entropy;
  if (reference_logp.defined()) {
    auto ref = reference_logp.index_select(0, torch::tensor(share.rows, torch::kInt64))
                   .narrow(1, 0, safe_logp.size(1))
                   .to(safe_logp.device(), safe_logp.dtype());
    auto terms = torch::where(out.candidate_mask, safe_logp.exp() * (safe_logp - ref),
                              torch::zeros_like(safe_logp));
    loss.reference_kl = terms.sum() / global_count;
    objective = objective + options_.reference_kl_coef * loss.reference_kl;
  }
  objective.backward();
  torch::NoGradGuard ng;
  // The KL stop measures the move from where this update began (else from the behaviour).
  auto begun =
      start_logp.defined()
          ? start_logp.index_select(0, torch::tensor(share.rows, torch::kInt64)).to(logp.device())
          : old;
  auto moved = torch::exp(logp.detach() - begun);
  loss.kl = ((moved - 1) - torch::log(moved)).sum().item<double>() / global_count;
  loss.clipped =
      (ratio - 1).abs().gt(options_.clip).to(torch::kFloat32).sum().item<double>() / global_count;
  return loss;
}

void PpoTrainer::AllReduceGradients() {
  // Runs with one rank too, which leaves every parameter a defined (zero if unused) gradient.
  torch::NoGradGuard ng;
  std::vector<torch::Tensor> grads;
  for (auto& p : params_)
    grads.push_back(p.grad().defined() ? p.grad().reshape({-1}) : torch::zeros({p.numel()}));
  auto flat = torch::cat(grads);
  if (all_reduce_) all_reduce_(flat);
  int64_t offset = 0;
  for (auto& p : params_) {
    auto g = flat.narrow(0, offset, p.numel()).view(p.sizes());
    if (p.grad().defined())
      p.mutable_grad().copy_(g);
    else
      p.mutable_grad() = g.clone();
    offset += p.numel();
  }
}

torch::Tensor PpoTrainer::MinibatchTerms(const ShareLoss& loss) const {
  // Each rank's terms cover its share (normalised by the whole minibatch): summed, they are
  // the minibatch's, so every rank (rank 0 logs them) reports the same stats as one rank.
  auto terms = torch::tensor({loss.policy.item<float>(), loss.value.item<float>(),
                              loss.entropy.item<float>(), static_cast<float>(loss.kl),
                              static_cast<float>(loss.clipped), loss.reference_kl.item<float>()});
  if (all_reduce_) all_reduce_(terms);
  return terms;
}

void PpoTrainer::StepAndRecord(const torch::Tensor& terms, PpoStats* stats) {
  stats->grad_norm += torch::nn::utils::clip_grad_norm_(params_, options_.max_grad_norm);
  optimizer_->step();
  stats->policy_loss += terms[kPolicyLossTerm].item<double>();
  stats->value_loss += terms[kValueLossTerm].item<double>();
  stats->entropy += terms[kEntropyTerm].item<double>();
  stats->approx_kl += terms[kApproxKlTerm].item<double>();
  stats->clip_fraction += terms[kClipFractionTerm].item<double>();
  stats->reference_kl += terms[kReferenceKlTerm].item<double>();
  ++stats->minibatches;
}

}  // namespace viper::learner
