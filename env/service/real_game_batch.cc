#include "env/service/real_game_batch.h"

#include "absl/container/flat_hash_set.h"
#include "absl/strings/str_cat.h"
#include "env/service/env_batch.h"

namespace viper::env {
namespace {

constexpr char kNothingHappens[] = "Nothing happens.";

template <typename Item>
absl::Status CheckSlots(const std::vector<Item>& items, int max_slots) {
  absl::flat_hash_map<int, size_t> seen;
  for (size_t i = 0; i < items.size(); ++i) {
    if (absl::Status s = CheckSlot(items[i].slot, max_slots, i, &seen); !s.ok()) return s;
  }
  return absl::OkStatus();
}

}  // namespace

RealGameBatch::RealGameBatch(std::shared_ptr<GameSource> games, int max_slots)
    : games_(std::move(games)), max_slots_(max_slots) {}

absl::StatusOr<std::vector<GameInfo>> RealGameBatch::ListGames(Split split, uint64_t seed) {
  absl::StatusOr<std::shared_ptr<const std::vector<alfred::GameFile>>> games =
      games_->List(std::string(SplitName(split)), seed);
  if (!games.ok()) return games.status();
  std::vector<GameInfo> out;
  out.reserve((*games)->size());
  for (const alfred::GameFile& g : **games) out.push_back({g.name, g.task_type});
  return out;
}

absl::StatusOr<std::vector<EnvObservation>> RealGameBatch::Reset(
    const std::vector<EnvResetItem>& items) {
  if (absl::Status s = CheckSlots(items, max_slots_); !s.ok()) return s;
  // Everything is checked and loaded before any slot changes.
  std::vector<std::unique_ptr<Slot>> fresh(items.size());
  for (size_t i = 0; i < items.size(); ++i) {
    const EnvResetItem& item = items[i];
    if (absl::Status s = item.options.Validate(); !s.ok()) {
      return absl::InvalidArgumentError(absl::StrCat("items[", i, "].options: ", s.message()));
    }
    absl::StatusOr<std::shared_ptr<const std::vector<alfred::GameFile>>> games =
        games_->List(std::string(SplitName(item.split)), item.options.seed);
    if (!games.ok())
      return absl::InvalidArgumentError(
          absl::StrCat("items[", i, "].split: ", games.status().message()));
    if (item.game_index < 0 || item.game_index >= static_cast<int>((*games)->size())) {
      return absl::InvalidArgumentError(absl::StrCat(
          "items[", i, "].game_index ", item.game_index, " is out of range for split ",
          SplitName(item.split), " (0..", static_cast<int>((*games)->size()) - 1, ")"));
    }
    auto slot = std::make_unique<Slot>();
    slot->file = (**games)[item.game_index];
    slot->options = item.options;
    const auto old = slots_.find(item.slot);
    if (old != slots_.end() && old->second->file.path == slot->file.path) {
      slot->problem = old->second->problem;
    } else {
      absl::StatusOr<std::shared_ptr<const alfred::Problem>> problem = games_->Load(slot->file);
      if (!problem.ok()) {
        return absl::FailedPreconditionError(absl::StrCat("items[", i, "]: game ", item.game_index,
                                                          " of ", SplitName(item.split), ": ",
                                                          problem.status().message()));
      }
      slot->problem = *std::move(problem);
    }
    const bool view_reusable = old != slots_.end() && old->second->problem == slot->problem &&
                               old->second->view != nullptr;
    if (item.options.render && !view_reusable) {
      absl::StatusOr<std::unique_ptr<RealGameView>> view = games_->View(slot->file, *slot->problem);
      if (!view.ok()) {
        return absl::FailedPreconditionError(absl::StrCat("items[", i, "]: game ", item.game_index,
                                                          " of ", SplitName(item.split), ": ",
                                                          view.status().message()));
      }
      slot->view = *std::move(view);
    }
    if (slot->problem->grammar == alfred::GrammarVersion::k2_1_2 &&
        item.options.data_version == DataVersion::k2_1_1) {
      return absl::InvalidArgumentError(
          absl::StrCat("items[", i, "].options: game ", item.game_index, " of ",
                       SplitName(item.split), " is a 2.1.2+ file; it cannot be played as 2.1.1"));
    }
    fresh[i] = std::move(slot);
  }
  std::vector<EnvObservation> out;
  out.reserve(items.size());
  for (size_t i = 0; i < items.size(); ++i) {
    std::unique_ptr<Slot>& slot = slots_[items[i].slot];
    Slot& s = *fresh[i];
    // The engine object is kept when the slot replays its game (its tables need no rebuilding).
    const bool same_game = slot != nullptr && slot->problem == s.problem;
    // data_version 2.1.3 plays a 2.1.1 file as ALFWorld's patch script makes it (2.1.2+ grammar).
    const alfred::GrammarVersion version = s.options.data_version == DataVersion::k2_1_1
                                               ? alfred::GrammarVersion::k2_1_1
                                               : alfred::GrammarVersion::k2_1_2;
    s.game = same_game && slot->game->version() == version
                 ? std::move(slot->game)
                 : std::make_unique<alfred::AlfredGame>(*s.problem, version);
    if (s.options.render) {
      if (s.view == nullptr) s.view = std::move(slot->view);  // made above when not reusable
      s.shown = std::make_unique<HouseholdEnv>(s.options);
      s.renderer = std::make_unique<Renderer>(s.options.image_size);
    }
    const std::string& welcome = s.game->Reset();
    s.goal = alfred::GoalOf(s.problem->task);
    absl::StatusOr<Expert> expert = Expert::Create(welcome, s.options.data_version);
    if (expert.ok()) s.expert.emplace(*std::move(expert));
    s.done = s.game->won();
    slot = std::move(fresh[i]);
    out.push_back(Observe(items[i].slot, *slot, welcome, 0.0, false));
  }
  return out;
}

absl::StatusOr<std::vector<EnvObservation>> RealGameBatch::Step(
    const std::vector<EnvStepItem>& items) {
  if (absl::Status s = CheckSlots(items, max_slots_); !s.ok()) return s;
  std::vector<Slot*> targets;
  for (size_t i = 0; i < items.size(); ++i) {
    if (absl::Status s = ValidateCommand(items[i].command, absl::StrCat("items[", i, "].command"));
        !s.ok())
      return s;
    const auto it = slots_.find(items[i].slot);
    if (it == slots_.end()) {
      return absl::FailedPreconditionError(
          absl::StrCat("items[", i, "].slot ", items[i].slot, " has never been reset"));
    }
    targets.push_back(it->second.get());
  }
  std::vector<EnvObservation> out;
  out.reserve(items.size());
  for (size_t i = 0; i < items.size(); ++i) {
    Slot& s = *targets[i];
    if (s.done) {
      out.push_back(Observe(items[i].slot, s, kNothingHappens, 0.0, false));
      continue;
    }
    const bool was_won = s.game->won();
    const std::string text = s.game->Step(items[i].command);
    ++s.steps;
    if (s.expert.has_value()) s.expert->Observe(items[i].command, text);
    s.done = s.game->won() || s.steps >= s.options.episode_cap;
    const double reward = s.game->won() && !was_won ? 1.0 : 0.0;
    out.push_back(Observe(items[i].slot, s, text, reward, s.game->last_command_admissible()));
  }
  return out;
}

EnvObservation RealGameBatch::Observe(int slot, Slot& s, const std::string& text, double reward,
                                      bool admissible) {
  EnvObservation obs;
  obs.slot = slot;
  obs.text = text;
  obs.admissible_commands = s.game->AdmissibleCommands();
  obs.reward = reward;
  obs.done = s.done;
  obs.won = s.game->won();
  obs.goal = s.goal;
  obs.task_type = s.file.task_type;
  obs.game_name = s.file.name;
  obs.steps = s.steps;
  obs.command_admissible = admissible;
  if (!s.done && s.expert.has_value()) obs.expert_action = s.expert->NextAction();
  if (s.options.render) {
    s.view->Show(*s.game, *s.shown);
    obs.frame = ToEnvFrame(s.renderer->Render(*s.shown));
  }
  return obs;
}

}  // namespace viper::env
