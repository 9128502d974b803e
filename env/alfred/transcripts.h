// Transcripts of ALFWorld's own engine as env/alfworld/record_transcripts.py writes them (one JSON
// line per episode), read for the differential test (`viper env diff`) and `viper bench alfred`.
#pragma once

#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "env/alfred/problem.h"
#include "nlohmann/json.hpp"

namespace viper::env::alfred {

struct TranscriptEpisode {
  std::string split, game, policy;
  int seed = 0;
  GrammarVersion version = GrammarVersion::k2_1_1;  // how the file was played ("data_version")
  std::string game_file;  // the game.tw-pddl it was recorded on, under the data folder
  nlohmann::json
      steps;  // [reset {text, admissible, won}, then {command, text, admissible, won}...]
  // A key naming the game as played: its file and grammar version.
  std::string GameKey() const { return game_file + "@" + GrammarVersionName(version).data(); }
};

// Errors name the file and line. `data` holds json_2.1.1/ (or is it).
absl::StatusOr<std::vector<TranscriptEpisode>> ReadTranscripts(const std::string& path,
                                                               const std::string& data);

}  // namespace viper::env::alfred
