#include "env/service/env_batch.h"

#include <cstring>
#include <utility>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "env/catalog.h"

namespace viper::env {
namespace {

std::string ItemField(size_t i, absl::string_view field) {
  return absl::StrCat("items[", i, "].", field);
}

bool SameOptions(const EnvOptions& a, const EnvOptions& b) {
  return a.episode_cap == b.episode_cap && a.image_size == b.image_size &&
         a.data_version == b.data_version && a.seed == b.seed && a.render == b.render;
}

}  // namespace

absl::Status CheckSlot(int slot, int max_slots, size_t i, absl::flat_hash_map<int, size_t>* seen) {
  if (slot < 0 || slot >= max_slots) {
    return absl::InvalidArgumentError(
        absl::StrCat(ItemField(i, "slot"), " ", slot, " is out of range (0..", max_slots - 1, ")"));
  }
  const auto [it, inserted] = seen->emplace(slot, i);
  if (!inserted) {
    return absl::InvalidArgumentError(
        absl::StrCat(ItemField(i, "slot"), " ", slot, " repeats ", ItemField(it->second, "slot")));
  }
  return absl::OkStatus();
}

absl::Status ValidateCommand(absl::string_view command, absl::string_view field) {
  if (command.size() > kMaxCommandBytes) {
    return absl::InvalidArgumentError(
        absl::StrCat(field, " is ", command.size(), " bytes (max ", kMaxCommandBytes, ")"));
  }
  for (size_t k = 0; k < command.size(); ++k) {
    const unsigned char c = static_cast<unsigned char>(command[k]);
    if (c < 0x20 || c == 0x7f) {
      return absl::InvalidArgumentError(
          absl::StrFormat("%s has control character 0x%02x at byte %d", field, c, k));
    }
  }
  return absl::OkStatus();
}

EnvFrame ToEnvFrame(const Frame& frame) {
  EnvFrame out;
  out.width = frame.rgb.cols;
  out.height = frame.rgb.rows;
  const size_t row_bytes = static_cast<size_t>(frame.rgb.cols) * frame.rgb.elemSize();
  out.rgb.resize(row_bytes * frame.rgb.rows);
  // Row by row: a Mat need not be continuous.
  for (int y = 0; y < frame.rgb.rows; ++y) {
    std::memcpy(out.rgb.data() + y * row_bytes, frame.rgb.ptr(y), row_bytes);
  }
  out.description = frame.description;
  out.entities = frame.entities;
  return out;
}

LocalEnvBatch::LocalEnvBatch(int max_slots) : max_slots_(max_slots) {}

int64_t LocalEnvBatch::FrameBytes(int slot) const {
  const auto it = slots_.find(slot);
  if (it == slots_.end() || !it->second->env.options().render) return 0;
  const int64_t size = it->second->env.options().image_size;
  return size * size * 3;
}

absl::StatusOr<PreparedReset> LocalEnvBatch::PrepareReset(const std::vector<EnvResetItem>& items,
                                                          int max_slots) {
  PreparedReset prepared;
  prepared.items_ = items;
  prepared.games_.reserve(items.size());
  absl::flat_hash_map<int, size_t> seen;
  for (size_t i = 0; i < items.size(); ++i) {
    const EnvResetItem& item = items[i];
    if (absl::Status s = CheckSlot(item.slot, max_slots, i, &seen); !s.ok()) return s;
    if (static_cast<int>(item.split) < 0 || static_cast<int>(item.split) >= kNumSplits) {
      return absl::InvalidArgumentError(
          absl::StrCat(ItemField(i, "split"), " ", static_cast<int>(item.split), " is unknown"));
    }
    if (absl::Status s = item.options.Validate(); !s.ok()) {
      return absl::InvalidArgumentError(absl::StrCat(ItemField(i, "options"), ": ", s.message()));
    }
    // Cheap (a shuffle of a few thousand task ids), so no cache that clients could grow.
    absl::StatusOr<GameSet> set = GameSet::Create(item.split, item.options.seed);
    if (!set.ok()) return set.status();
    if (item.game_index < 0 || item.game_index >= set->size()) {
      return absl::InvalidArgumentError(absl::StrCat(
          ItemField(i, "game_index"), " ", item.game_index, " is out of range for split ",
          SplitName(item.split), " (0..", set->size() - 1, ")"));
    }
    absl::StatusOr<Game> game = set->Generate(item.game_index);
    if (!game.ok()) {
      return absl::InvalidArgumentError(
          absl::StrCat(ItemField(i, "game_index"), ": ", game.status().message()));
    }
    prepared.games_.push_back(*std::move(game));
  }
  return prepared;
}

std::vector<EnvObservation> LocalEnvBatch::Reset(const PreparedReset& prepared) {
  std::vector<EnvObservation> out;
  out.reserve(prepared.items_.size());
  for (size_t i = 0; i < prepared.items_.size(); ++i) {
    const EnvResetItem& item = prepared.items_[i];
    std::unique_ptr<Slot>& slot = slots_[item.slot];
    // HouseholdEnv takes its options at construction; keep the instance when they are unchanged.
    if (slot == nullptr || !SameOptions(slot->env.options(), item.options)) {
      slot = std::make_unique<Slot>(item.options);
    }
    const std::string& welcome = slot->env.Reset(prepared.games_[i]);
    absl::StatusOr<Expert> expert = Expert::Create(welcome, item.options.data_version);
    // Every generated goal parses; a failure would be a generator bug, and only the expert
    // action is lost then.
    slot->expert.reset();
    if (expert.ok()) slot->expert.emplace(*std::move(expert));
    out.push_back(Observe(item.slot, *slot, welcome, 0.0, false));
  }
  return out;
}

absl::StatusOr<std::vector<EnvObservation>> LocalEnvBatch::Reset(
    const std::vector<EnvResetItem>& items) {
  absl::StatusOr<PreparedReset> prepared = PrepareReset(items, max_slots_);
  if (!prepared.ok()) return prepared.status();
  return Reset(*prepared);
}

absl::Status LocalEnvBatch::CheckStepItems(const std::vector<EnvStepItem>& items, int max_slots) {
  absl::flat_hash_map<int, size_t> seen;
  for (size_t i = 0; i < items.size(); ++i) {
    const EnvStepItem& item = items[i];
    if (absl::Status s = CheckSlot(item.slot, max_slots, i, &seen); !s.ok()) return s;
    if (absl::Status s = ValidateCommand(item.command, ItemField(i, "command")); !s.ok()) return s;
  }
  return absl::OkStatus();
}

absl::StatusOr<std::vector<EnvObservation>> LocalEnvBatch::Step(
    const std::vector<EnvStepItem>& items) {
  if (absl::Status s = CheckStepItems(items, max_slots_); !s.ok()) return s;
  std::vector<Slot*> targets;
  targets.reserve(items.size());
  for (size_t i = 0; i < items.size(); ++i) {
    const EnvStepItem& item = items[i];
    const auto it = slots_.find(item.slot);
    if (it == slots_.end()) {
      return absl::FailedPreconditionError(
          absl::StrCat(ItemField(i, "slot"), " ", item.slot, " has never been reset"));
    }
    targets.push_back(it->second.get());
  }
  std::vector<EnvObservation> out;
  out.reserve(items.size());
  for (size_t i = 0; i < items.size(); ++i) {
    const StepResult r = targets[i]->env.Step(items[i].command);
    if (targets[i]->expert.has_value())
      targets[i]->expert->Observe(items[i].command, *r.observation);
    out.push_back(Observe(items[i].slot, *targets[i], *r.observation, r.reward, r.admissible));
  }
  return out;
}

absl::StatusOr<std::vector<GameInfo>> ListBuiltinGames(Split split, uint64_t seed) {
  absl::StatusOr<GameSet> set = GameSet::Create(split, seed);
  if (!set.ok()) return set.status();
  std::vector<GameInfo> games;
  games.reserve(set->size());
  for (int i = 0; i < set->size(); ++i) {
    absl::StatusOr<Game> game = set->Generate(i);
    if (!game.ok()) return game.status();
    games.push_back({game->name, std::string(TaskTypeName(game->task.type))});
  }
  return games;
}

absl::StatusOr<std::vector<GameInfo>> LocalEnvBatch::ListGames(Split split, uint64_t seed) {
  return ListBuiltinGames(split, seed);
}

EnvObservation LocalEnvBatch::Observe(int slot, Slot& s, const std::string& text, double reward,
                                      bool command_admissible) {
  EnvObservation obs;
  obs.slot = slot;
  obs.text = text;
  obs.admissible_commands = s.env.AdmissibleCommands();
  obs.reward = reward;
  obs.done = s.env.done();
  obs.won = s.env.won();
  obs.goal = s.env.goal();
  obs.task_type = std::string(TaskTypeName(s.env.game().task.type));
  obs.game_name = s.env.game().name;
  obs.steps = s.env.steps();
  obs.command_admissible = command_admissible;
  if (!s.env.done() && s.expert.has_value()) obs.expert_action = s.expert->NextAction();
  if (s.env.options().render) obs.frame = ToEnvFrame(s.renderer.Render(s.env));
  return obs;
}

}  // namespace viper::env
