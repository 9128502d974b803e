// The playable games of an ALFWorld data folder ($ALFWORLD_DATA/json_2.1.1/<split>/...), listed by
// ALFWorld's own loader rules (traj_data.json beside, no "movable"/"Sliced" trials, solvable:
// true) and sorted by path, as env/alfworld/games.py lists them for the real engine, so a
// game_index names the same game on both backends. Thread-safe; listings and loaded games are
// cached.
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/container/flat_hash_map.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "env/alfred/problem.h"

namespace viper::env::alfred {

struct GameFile {
  std::string name;       // "<task-dir>/<trial>", relative to the split folder
  std::string path;       // .../game.tw-pddl
  std::string task_type;  // traj_data.json's task_type
  // Games of the built-in generator (no file; `path` is then a key "generated:<seed>/<split>/<i>").
  int index = -1;
  uint64_t seed = 0;
  std::string split;
};

class GameLibrary {
 public:
  // `data` holds json_2.1.1/ (or is it). Errors name the folder.
  static absl::StatusOr<std::shared_ptr<GameLibrary>> Open(const std::string& data);

  const std::string& root() const { return root_; }
  // The games of a split folder. "train" falls back to "valid_train" (the 200-game train sample
  // shipped beside the repository) when there is no train folder.
  // Shared and immutable: resets look a game up here every episode.
  absl::StatusOr<std::shared_ptr<const std::vector<GameFile>>> List(const std::string& split)
      ABSL_LOCKS_EXCLUDED(mu_);
  absl::StatusOr<std::shared_ptr<const Problem>> Load(const GameFile& game)
      ABSL_LOCKS_EXCLUDED(mu_);

 private:
  explicit GameLibrary(std::string root) : root_(std::move(root)) {}
  absl::StatusOr<std::vector<GameFile>> Scan(const std::string& folder) const;

  const std::string root_;
  absl::Mutex mu_;
  absl::flat_hash_map<std::string, std::shared_ptr<const std::vector<GameFile>>> listings_
      ABSL_GUARDED_BY(mu_);
  absl::flat_hash_map<std::string, std::shared_ptr<const Problem>> problems_ ABSL_GUARDED_BY(mu_);
};

// The folder a split's games are in under `root` (json_2.1.1): the split's name, or "valid_train"
// for "train" when only the 200-game train sample is there.
std::string SplitFolder(const std::string& root, const std::string& split);

// "Your task is to: put a mug in cabinet." -> "put a mug in cabinet"
std::string GoalOf(const std::string& task_sentence);

}  // namespace viper::env::alfred
