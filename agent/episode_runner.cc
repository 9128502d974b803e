#include "agent/episode_runner.h"

#include <cmath>

#include "absl/strings/str_cat.h"
#include "agent/prompt.h"
#include "common/status_macros.h"

namespace viper::agent {

absl::StatusOr<std::vector<Choice>> PolicyChooser::Choose(const std::vector<Decision>& decisions) {
  torch::NoGradGuard no_grad;
  VIPER_ASSIGN_OR_RETURN(models::ScoringOutput out, policy_->Score(decisions));
  auto log_probs = out.log_probs.to(torch::kCPU, torch::kFloat32).contiguous();
  torch::Tensor values;
  if (out.values.defined()) values = out.values.to(torch::kCPU, torch::kFloat32).contiguous();
  std::vector<Choice> choices;
  for (size_t b = 0; b < decisions.size(); ++b) {
    const int k = static_cast<int>(decisions[b].candidates.size());
    const float* lp = log_probs[b].data_ptr<float>();
    int chosen = 0;
    if (greedy_) {
      for (int i = 1; i < k; ++i) if (lp[i] > lp[chosen]) chosen = i;
    } else {
      double u = rng_.UniformReal(), acc = 0;
      chosen = k - 1;
      for (int i = 0; i < k; ++i) {
        acc += std::exp(static_cast<double>(lp[i]));
        if (u < acc) {
          chosen = i;
          break;
        }
      }
    }
    Choice c;
    c.index = chosen;
    c.logp = lp[chosen];
    c.value = values.defined() ? values[b].item<float>() : 0.f;
    choices.push_back(c);
  }
  return choices;
}

absl::StatusOr<std::vector<Choice>> RandomChooser::Choose(const std::vector<Decision>& decisions) {
  std::vector<Choice> out;
  for (const Decision& d : decisions) {
    Choice c;
    c.index = static_cast<int>(rng_.Uniform(d.candidates.size()));
    c.logp = -std::log(static_cast<float>(d.candidates.size()));
    out.push_back(c);
  }
  return out;
}

EpisodeRunner::EpisodeRunner(env::BatchedEnv* envs, Describer* describer, ActionChooser* chooser, RunnerOptions options)
    : envs_(envs), describer_(describer), chooser_(chooser), options_(std::move(options)) {
  if (describer_->needs_frames()) options_.env.render = true;
  slots_.resize(options_.num_envs);
  next_seq_ = options_.first_seq;
}

absl::Status EpisodeRunner::StartEpisode(int slot, const GameRef& game) {
  env::EnvResetItem item;
  item.slot = slot;
  item.split = game.split;
  item.game_index = game.index;
  item.options = options_.env;
  VIPER_ASSIGN_OR_RETURN(auto obs, envs_->Reset({item}));
  Slot& s = slots_[slot];
  s.active = true;
  s.obs = std::move(obs[0]);
  s.history.clear();
  s.episode = protocol::Episode();
  s.episode.id = {options_.actor_id, options_.incarnation, next_seq_++};
  s.episode.policy_version = policy_version_;
  s.episode.task_type = s.obs.task_type;
  s.episode.game = s.obs.game_name;
  return absl::OkStatus();
}

absl::Status EpisodeRunner::Run(const NextGame& next, const OnEpisode& on_episode,
                                const std::function<bool()>& between_steps) {
  for (int i = 0; i < options_.num_envs; ++i) {
    slots_[i].active = false;
    if (auto g = next(); g.has_value()) VIPER_RETURN_IF_ERROR(StartEpisode(i, *g));
  }
  while (true) {
    std::vector<int> active;
    for (int i = 0; i < options_.num_envs; ++i) if (slots_[i].active) active.push_back(i);
    if (active.empty()) return absl::OkStatus();
    if (between_steps && !between_steps()) return absl::OkStatus();

    std::vector<const env::EnvObservation*> obs;
    for (int i : active) obs.push_back(&slots_[i].obs);
    VIPER_ASSIGN_OR_RETURN(std::vector<std::string> descriptions, describer_->Describe(obs));
    if (descriptions.size() != active.size()) {
      return absl::InternalError(absl::StrCat("describer returned ", descriptions.size(), " descriptions for ",
                                              active.size(), " observations"));
    }
    std::vector<Decision> decisions;
    for (size_t j = 0; j < active.size(); ++j) {
      Slot& s = slots_[active[j]];
      decisions.push_back({s.obs.goal, descriptions[j], RecentActions(s.history), s.obs.admissible_commands});
    }
    VIPER_ASSIGN_OR_RETURN(std::vector<Choice> choices, chooser_->Choose(decisions));
    std::vector<env::EnvStepItem> steps;
    for (size_t j = 0; j < active.size(); ++j) {
      Slot& s = slots_[active[j]];
      protocol::StepRecord r;
      r.goal = decisions[j].goal;
      r.description = std::move(decisions[j].description);
      r.past_actions = std::move(decisions[j].past_actions);
      r.candidates = std::move(decisions[j].candidates);
      r.chosen = choices[j].index;
      r.behaviour_logp = choices[j].logp;
      r.value = choices[j].value;
      steps.push_back({active[j], r.candidates[r.chosen]});
      s.history.push_back(r.candidates[r.chosen]);
      s.episode.steps.push_back(std::move(r));
    }
    VIPER_ASSIGN_OR_RETURN(auto results, envs_->Step(steps));
    env_steps_ += static_cast<int64_t>(active.size());
    for (size_t j = 0; j < active.size(); ++j) {
      Slot& s = slots_[active[j]];
      s.obs = std::move(results[j]);
      protocol::StepRecord& r = s.episode.steps.back();
      r.reward = static_cast<float>(s.obs.reward);
      r.done = s.obs.done;
      if (!s.obs.done) continue;
      s.episode.won = s.obs.won;
      s.active = false;
      ++episodes_;
      VIPER_RETURN_IF_ERROR(on_episode(std::move(s.episode)));
      if (auto g = next(); g.has_value()) VIPER_RETURN_IF_ERROR(StartEpisode(active[j], *g));
    }
  }
}

}  // namespace viper::agent
