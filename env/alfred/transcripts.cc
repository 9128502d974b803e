#include "env/alfred/transcripts.h"

#include <filesystem>
#include <fstream>

#include "absl/strings/str_cat.h"
#include "env/alfred/game_library.h"

namespace viper::env::alfred {

absl::StatusOr<std::vector<TranscriptEpisode>> ReadTranscripts(const std::string& path,
                                                               const std::string& data) {
  std::ifstream in(path);
  if (!in) return absl::NotFoundError(absl::StrCat("cannot open transcripts ", path));
  const std::string root =
      std::filesystem::exists(data + "/json_2.1.1") ? data + "/json_2.1.1" : data;
  std::vector<TranscriptEpisode> episodes;
  std::string line;
  for (int number = 1; std::getline(in, line); ++number) {
    if (line.empty()) continue;
    const nlohmann::json e = nlohmann::json::parse(line, nullptr, false);
    if (e.is_discarded() || !e.is_object() || !e.contains("steps") || !e["steps"].is_array() ||
        e["steps"].empty() || !e.value("split", nlohmann::json()).is_string() ||
        !e.value("game", nlohmann::json()).is_string()) {
      return absl::InvalidArgumentError(absl::StrCat(path, ":", number, ": not a transcript line"));
    }
    TranscriptEpisode t;
    t.split = e["split"].get<std::string>();
    t.game = e["game"].get<std::string>();
    t.policy = e.value("policy", "");
    t.seed = e.value("seed", 0);
    t.version = e.value("data_version", "2.1.1") == "2.1.1" ? GrammarVersion::k2_1_1
                                                            : GrammarVersion::k2_1_2;
    t.game_file = absl::StrCat(root, "/", SplitFolder(root, t.split), "/", t.game, "/game.tw-pddl");
    t.steps = e["steps"];
    for (size_t s = 1; s < t.steps.size(); ++s) {
      if (!t.steps[s].is_object() || !t.steps[s].value("command", nlohmann::json()).is_string()) {
        return absl::InvalidArgumentError(
            absl::StrCat(path, ":", number, ": step ", s, " has no command"));
      }
    }
    episodes.push_back(std::move(t));
  }
  return episodes;
}

}  // namespace viper::env::alfred
