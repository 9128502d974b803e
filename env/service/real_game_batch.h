// ALFWorld games played in this process by the built-in engine (env/alfred), behind the batched
// Reset/Step API: real game files (an ALFWorld data folder) or the built-in generator's games
// written as the same PDDL problems. On both it gives the same texts, admissible commands and
// wins as ALFWorld's own engine (alfworld_diff_test, alfworld_export_diff_test), thousands of
// times faster.
// expert_action is the rule-based expert following the episode's text. Frames come from the
// project's renderer drawing the engine's state (RealGameView): they stand in for THOR's.
#pragma once

#include <memory>
#include <optional>
#include <vector>

#include "absl/container/flat_hash_map.h"
#include "env/alfred/alfred_game.h"
#include "env/alfred/game_library.h"
#include "env/env_observation.h"
#include "env/expert.h"
#include "env/household_env.h"
#include "env/renderer.h"
#include "env/service/game_source.h"
#include "env/service/real_game_view.h"

namespace viper::env {

// Not thread-safe: callers serialise calls.
class RealGameBatch final : public BatchedEnv {
 public:
  RealGameBatch(std::shared_ptr<GameSource> games, int max_slots);

  absl::StatusOr<std::vector<EnvObservation>> Reset(
      const std::vector<EnvResetItem>& items) override;
  absl::StatusOr<std::vector<EnvObservation>> Step(const std::vector<EnvStepItem>& items) override;
  absl::StatusOr<std::vector<GameInfo>> ListGames(Split split, uint64_t seed) override;

 private:
  struct Slot {
    alfred::GameFile file;
    std::shared_ptr<const alfred::Problem> problem;
    std::unique_ptr<alfred::AlfredGame> game;
    EnvOptions options;
    std::string goal;
    int steps = 0;
    bool done = false;
    std::optional<Expert> expert;
    // Rendering slots only: the drawable view of the game and the env it is shown through.
    std::unique_ptr<RealGameView> view;
    std::unique_ptr<HouseholdEnv> shown;
    std::unique_ptr<Renderer> renderer;
  };
  EnvObservation Observe(int slot, Slot& s, const std::string& text, double reward,
                         bool admissible);

  std::shared_ptr<GameSource> games_;
  int max_slots_;
  absl::flat_hash_map<int, std::unique_ptr<Slot>> slots_;
};

}  // namespace viper::env
