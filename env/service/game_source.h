// Where the games RealGameBatch plays come from: the game.tw-pddl files of an ALFWorld data
// folder, or the built-in generator's games written as the same PDDL problems (env/generated).
// Either way the engine is env/alfred, so both play by ALFWorld's rules and speak its text.
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/container/flat_hash_map.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "env/alfred/game_library.h"
#include "env/alfred/problem.h"
#include "env/game.h"
#include "env/service/real_game_view.h"

namespace viper::env {

class GameSource {
 public:
  virtual ~GameSource() = default;
  // The games of `split` in game_index order; `seed` selects the generator's games (files ignore
  // it). Shared and immutable: resets look a game up here every episode.
  virtual absl::StatusOr<std::shared_ptr<const std::vector<alfred::GameFile>>> List(
      const std::string& split, uint64_t seed) = 0;
  virtual absl::StatusOr<std::shared_ptr<const alfred::Problem>> Load(
      const alfred::GameFile& game) = 0;
  // What the renderer draws for the game's states.
  virtual absl::StatusOr<std::unique_ptr<RealGameView>> View(const alfred::GameFile& game,
                                                             const alfred::Problem& problem) = 0;
};

// Real ALFWorld game files.
class FileGames final : public GameSource {
 public:
  explicit FileGames(std::shared_ptr<alfred::GameLibrary> library) : library_(std::move(library)) {}
  absl::StatusOr<std::shared_ptr<const std::vector<alfred::GameFile>>> List(
      const std::string& split, uint64_t seed) override;
  absl::StatusOr<std::shared_ptr<const alfred::Problem>> Load(const alfred::GameFile& game) override;
  absl::StatusOr<std::unique_ptr<RealGameView>> View(const alfred::GameFile& game,
                                                     const alfred::Problem& problem) override;

 private:
  std::shared_ptr<alfred::GameLibrary> library_;
};

// The built-in generator's games (train, valid_seen, valid_unseen). Thread-safe.
class GeneratedGames final : public GameSource {
 public:
  absl::StatusOr<std::shared_ptr<const std::vector<alfred::GameFile>>> List(
      const std::string& split, uint64_t seed) override ABSL_LOCKS_EXCLUDED(mu_);
  absl::StatusOr<std::shared_ptr<const alfred::Problem>> Load(const alfred::GameFile& game) override;
  absl::StatusOr<std::unique_ptr<RealGameView>> View(const alfred::GameFile& game,
                                                     const alfred::Problem& problem) override;

 private:
  absl::StatusOr<Game> Generate(const alfred::GameFile& game) ABSL_LOCKS_EXCLUDED(mu_);
  absl::StatusOr<const GameSet*> SetOf(Split split, uint64_t seed) ABSL_LOCKS_EXCLUDED(mu_);

  absl::Mutex mu_;
  absl::flat_hash_map<std::pair<int, uint64_t>, std::unique_ptr<GameSet>> sets_ ABSL_GUARDED_BY(mu_);
  absl::flat_hash_map<std::pair<int, uint64_t>, std::shared_ptr<const std::vector<alfred::GameFile>>>
      listings_ ABSL_GUARDED_BY(mu_);
};

}  // namespace viper::env
