#include "protocol/episode_codec.h"

#include <cmath>
#include <string>
#include <utility>

#include "absl/strings/escaping.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/string_view.h"
#include "common/validation.h"

namespace viper::protocol {
namespace {

std::string StepField(size_t i, absl::string_view field) {
  return absl::StrCat("steps[", i, "].", field);
}

absl::Status CheckBytes(absl::string_view value, size_t max, absl::string_view field,
                        bool allow_empty) {
  if (!allow_empty && value.empty())
    return absl::InvalidArgumentError(absl::StrCat(field, " is empty"));
  if (value.size() > max) {
    return absl::InvalidArgumentError(
        absl::StrCat(field, " is ", value.size(), " bytes (max ", max, ")"));
  }
  return absl::OkStatus();
}

absl::Status CheckFinite(float value, absl::string_view field) {
  if (!std::isfinite(value)) {
    return absl::InvalidArgumentError(absl::StrCat(field, " is not finite (", value, ")"));
  }
  return absl::OkStatus();
}

absl::Status ValidateStep(const StepRecord& s, size_t i, size_t num_steps) {
  if (absl::Status st = CheckBytes(s.goal, kMaxTextBytes, StepField(i, "goal"), true); !st.ok()) {
    return st;
  }
  if (absl::Status st = CheckBytes(s.description, kMaxTextBytes, StepField(i, "description"), true);
      !st.ok()) {
    return st;
  }
  if (s.past_actions.size() > kMaxPastActions) {
    return absl::InvalidArgumentError(absl::StrCat(StepField(i, "past_actions"), " has ",
                                                   s.past_actions.size(), " entries (max ",
                                                   kMaxPastActions, ")"));
  }
  for (size_t k = 0; k < s.past_actions.size(); ++k) {
    if (absl::Status st = CheckBytes(s.past_actions[k], kMaxActionBytes,
                                     StepField(i, absl::StrCat("past_actions[", k, "]")), true);
        !st.ok()) {
      return st;
    }
  }
  if (s.candidates.empty() || s.candidates.size() > kMaxCandidates) {
    return absl::InvalidArgumentError(absl::StrCat(StepField(i, "candidates"), " has ",
                                                   s.candidates.size(), " entries (allowed 1..",
                                                   kMaxCandidates, ")"));
  }
  for (size_t k = 0; k < s.candidates.size(); ++k) {
    if (absl::Status st = CheckBytes(s.candidates[k], kMaxActionBytes,
                                     StepField(i, absl::StrCat("candidates[", k, "]")), false);
        !st.ok()) {
      return st;
    }
  }
  if (s.chosen < 0 || static_cast<size_t>(s.chosen) >= s.candidates.size()) {
    return absl::InvalidArgumentError(absl::StrCat(StepField(i, "chosen"), " ", s.chosen,
                                                   " is out of range (0..", s.candidates.size() - 1,
                                                   ")"));
  }
  if (absl::Status st = CheckFinite(s.behaviour_logp, StepField(i, "behaviour_logp")); !st.ok()) {
    return st;
  }
  if (s.behaviour_logp > kMaxBehaviourLogp) {
    return absl::InvalidArgumentError(absl::StrCat(
        StepField(i, "behaviour_logp"), " is ", s.behaviour_logp, " (a log-probability is <= 0)"));
  }
  if (absl::Status st = CheckFinite(s.value, StepField(i, "value")); !st.ok()) return st;
  if (absl::Status st = CheckFinite(s.reward, StepField(i, "reward")); !st.ok()) return st;
  const bool last = i + 1 == num_steps;
  if (s.done != last) {
    return absl::InvalidArgumentError(
        last ? absl::StrCat(StepField(i, "done"),
                            " is false on the last step (episodes are sent "
                            "when they have ended)")
             : absl::StrCat(StepField(i, "done"), " is true before the last step (", num_steps,
                            " steps)"));
  }
  return absl::OkStatus();
}

}  // namespace

absl::Status ValidateActorId(absl::string_view actor_id, absl::string_view field) {
  if (actor_id.empty() || actor_id.size() > kMaxActorIdLength) {
    return absl::InvalidArgumentError(absl::StrCat(field, " must be 1..", kMaxActorIdLength,
                                                   " characters, got ", actor_id.size()));
  }
  return CheckPrintableToken(actor_id, field);
}

absl::Status ValidateEpisode(const Episode& e) {
  if (absl::Status st = ValidateActorId(e.id.actor_id); !st.ok()) return st;
  if (e.policy_version < 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("policy_version must be >= 0, got ", e.policy_version));
  }
  if (e.task_type.empty() || e.task_type.size() > kMaxTaskTypeLength) {
    return absl::InvalidArgumentError(absl::StrCat("task_type must be 1..", kMaxTaskTypeLength,
                                                   " characters, got ", e.task_type.size()));
  }
  for (char c : e.task_type) {
    if (!((c >= 'a' && c <= 'z') || (c >= '0' && c <= '9') || c == '_')) {
      return absl::InvalidArgumentError(
          absl::StrCat("task_type \"", absl::CHexEscape(e.task_type),
                       "\" is not a task type name (allowed: a-z, 0-9, _)"));
    }
  }
  if (absl::Status st = CheckBytes(e.game, kMaxGameLength, "game", true); !st.ok()) return st;
  if (e.steps.empty() || e.steps.size() > kMaxSteps) {
    return absl::InvalidArgumentError(
        absl::StrCat("steps has ", e.steps.size(), " entries (allowed 1..", kMaxSteps, ")"));
  }
  for (size_t i = 0; i < e.steps.size(); ++i) {
    if (absl::Status st = ValidateStep(e.steps[i], i, e.steps.size()); !st.ok()) return st;
  }
  return absl::OkStatus();
}

std::string EpisodeIdString(const EpisodeId& id) {
  return absl::StrCat(absl::CHexEscape(id.actor_id), "/", id.incarnation, "/", id.seq);
}

void ToProto(const EpisodeId& id, v1::EpisodeId* out) {
  out->set_actor_id(id.actor_id);
  out->set_incarnation(id.incarnation);
  out->set_seq(id.seq);
}

void ToProto(const Episode& e, v1::Episode* out) {
  ToProto(e.id, out->mutable_id());
  out->set_policy_version(e.policy_version);
  out->set_task_type(e.task_type);
  out->set_game(e.game);
  out->set_won(e.won);
  out->mutable_steps()->Reserve(static_cast<int>(e.steps.size()));
  for (const StepRecord& s : e.steps) {
    v1::Step* p = out->add_steps();
    p->set_goal(s.goal);
    p->set_description(s.description);
    for (const std::string& a : s.past_actions) p->add_past_actions(a);
    p->mutable_candidates()->Reserve(static_cast<int>(s.candidates.size()));
    for (const std::string& c : s.candidates) p->add_candidates(c);
    p->set_chosen(s.chosen);
    p->set_behaviour_logp(s.behaviour_logp);
    p->set_value(s.value);
    p->set_reward(s.reward);
    p->set_done(s.done);
  }
}

v1::Episode ToProto(const Episode& episode) {
  v1::Episode out;
  ToProto(episode, &out);
  return out;
}

EpisodeId FromProto(const v1::EpisodeId& id) {
  return EpisodeId{id.actor_id(), id.incarnation(), id.seq()};
}

Episode FromProto(const v1::Episode& p) {
  Episode e;
  e.id = FromProto(p.id());
  e.policy_version = p.policy_version();
  e.task_type = p.task_type();
  e.game = p.game();
  e.won = p.won();
  e.steps.reserve(p.steps_size());
  for (const v1::Step& ps : p.steps()) {
    StepRecord& s = e.steps.emplace_back();
    s.goal = ps.goal();
    s.description = ps.description();
    s.past_actions.assign(ps.past_actions().begin(), ps.past_actions().end());
    s.candidates.assign(ps.candidates().begin(), ps.candidates().end());
    s.chosen = ps.chosen();
    s.behaviour_logp = ps.behaviour_logp();
    s.value = ps.value();
    s.reward = ps.reward();
    s.done = ps.done();
  }
  return e;
}

Episode FromProto(v1::Episode&& p) {
  Episode e;
  e.id = FromProto(p.id());
  e.policy_version = p.policy_version();
  e.task_type = std::move(*p.mutable_task_type());
  e.game = std::move(*p.mutable_game());
  e.won = p.won();
  e.steps.reserve(p.steps_size());
  for (v1::Step& ps : *p.mutable_steps()) {
    StepRecord& s = e.steps.emplace_back();
    // Descriptions and candidate lists are most of an episode's bytes; do not copy them twice.
    s.goal = std::move(*ps.mutable_goal());
    s.description = std::move(*ps.mutable_description());
    for (std::string& a : *ps.mutable_past_actions()) s.past_actions.push_back(std::move(a));
    s.candidates.reserve(ps.candidates_size());
    for (std::string& c : *ps.mutable_candidates()) s.candidates.push_back(std::move(c));
    s.chosen = ps.chosen();
    s.behaviour_logp = ps.behaviour_logp();
    s.value = ps.value();
    s.reward = ps.reward();
    s.done = ps.done();
  }
  return e;
}

}  // namespace viper::protocol
