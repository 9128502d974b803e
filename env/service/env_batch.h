// E household environments in this process behind the batched Reset/Step API, each with its own
// renderer. EnvServiceImpl keeps one per session, so in-process and remote envs are the same code.
#pragma once

#include <cstdint>
#include <memory>
#include <optional>
#include <vector>

#include "absl/container/flat_hash_map.h"
#include "absl/status/statusor.h"
#include "env/env_observation.h"
#include "env/expert.h"
#include "env/game.h"
#include "env/household_env.h"
#include "env/renderer.h"

namespace viper::env {

inline constexpr int kDefaultMaxSlots = 256;
inline constexpr size_t kMaxCommandBytes = 512;

// Validated reset items with their generated games, ready to apply.
class PreparedReset {
 public:
  int size() const { return static_cast<int>(items_.size()); }

 private:
  friend class LocalEnvBatch;
  std::vector<EnvResetItem> items_;
  std::vector<Game> games_;
};

// Not thread-safe: callers serialise calls (EnvServiceImpl holds a per-session mutex).
class LocalEnvBatch final : public BatchedEnv {
 public:
  // Slots are 0..max_slots-1.
  explicit LocalEnvBatch(int max_slots = kDefaultMaxSlots);

  int max_slots() const { return max_slots_; }
  int num_slots() const { return static_cast<int>(slots_.size()); }  // slots reset so far
  bool has_slot(int slot) const { return slots_.contains(slot); }
  // Bytes of RGB a frame of this slot takes; 0 when it does not render or was never reset.
  int64_t FrameBytes(int slot) const;

  // Checks every item (slot range, distinct slots, options, game index) and generates the games,
  // without touching any slot. Errors are INVALID_ARGUMENT naming the item, e.g. "items[2].slot".
  static absl::StatusOr<PreparedReset> PrepareReset(const std::vector<EnvResetItem>& items,
                                                    int max_slots);
  // The stateless part of Step's checks: slot range, distinct slots, commands.
  static absl::Status CheckStepItems(const std::vector<EnvStepItem>& items, int max_slots);
  // Applies a reset prepared for this batch's max_slots.
  std::vector<EnvObservation> Reset(const PreparedReset& prepared);

  absl::StatusOr<std::vector<EnvObservation>> Reset(
      const std::vector<EnvResetItem>& items) override;
  // Each command is at most kMaxCommandBytes without control characters (INVALID_ARGUMENT);
  // a slot never reset is FAILED_PRECONDITION. Nothing is stepped unless every item is valid.
  absl::StatusOr<std::vector<EnvObservation>> Step(const std::vector<EnvStepItem>& items) override;
  absl::StatusOr<std::vector<GameInfo>> ListGames(Split split, uint64_t seed) override;

 private:
  struct Slot {
    explicit Slot(const EnvOptions& options) : env(options), renderer(options.image_size) {}
    HouseholdEnv env;
    Renderer renderer;
    std::optional<Expert> expert;  // follows the episode's text; its NextAction is expert_action
  };
  EnvObservation Observe(int slot, Slot& s, const std::string& text, double reward,
                         bool command_admissible);

  int max_slots_;
  // unique_ptr: slots hold large state and are looked up far more often than created.
  absl::flat_hash_map<int, std::unique_ptr<Slot>> slots_;
};

// Checks items[i].slot: in 0..max_slots-1 and not named by an earlier item (`seen` maps slots to
// the items that named them). Errors name the items, e.g. "items[2].slot 3 repeats items[0].slot".
absl::Status CheckSlot(int slot, int max_slots, size_t i, absl::flat_hash_map<int, size_t>* seen);

// Checks that a command is at most kMaxCommandBytes and has no control characters; `field`
// names it in the message.
absl::Status ValidateCommand(absl::string_view command, absl::string_view field);

// The generated games of a split in index order, named as Reset names them.
absl::StatusOr<std::vector<GameInfo>> ListBuiltinGames(Split split, uint64_t seed);

// Copies a rendered frame into its transport form.
EnvFrame ToEnvFrame(const Frame& frame);

}  // namespace viper::env
