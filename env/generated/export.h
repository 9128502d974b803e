// Writes games of the built-in generator as an ALFWorld data folder
// (<out>/json_2.1.1/<split>/<task-dir>/<trial>/{game.tw-pddl,traj_data.json}), so that ALFWorld's
// own engine plays them (env/alfworld) and the differential test runs on them as on real games.
// The domain and grammar are taken from a real ALFWorld 2.1.1 game file: the exported files
// differ from ALFWorld's only in their problem and task sentence.
#pragma once

#include <cstdint>
#include <string>

#include "absl/status/statusor.h"
#include "env/game.h"

namespace viper::env {

struct ExportRequest {
  Split split = Split::kValidSeen;
  uint64_t seed = kDefaultGenerationSeed;
  int games = -1;    // the first N games of the split; -1: all
  std::string like;  // an ALFWorld data folder, or one game.tw-pddl, to take domain and grammar from
  std::string out;   // the data folder to write (its split folder must not hold games yet)
};

struct ExportResult {
  int games = 0;
  std::string split_folder;  // <out>/json_2.1.1/<split>
};

absl::StatusOr<ExportResult> ExportGames(const ExportRequest& request);

}  // namespace viper::env
