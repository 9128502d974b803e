// `viper env diff`: replays transcripts of ALFWorld's own engine
// (env/alfworld/record_transcripts.py) through the built-in engine's reading of the same game files
// and counts where they differ.
#include <filesystem>
#include <fstream>
#include <iostream>
#include <map>
#include <string>
#include <vector>

#include "absl/container/flat_hash_map.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "cli/commands.h"
#include "env/alfred/alfred_game.h"
#include "env/alfred/transcripts.h"
#include "nlohmann/json.hpp"

namespace viper::cli {
namespace {

using nlohmann::json;

struct DiffCounts {
  int episodes = 0, episodes_differing = 0, steps = 0;
  std::map<std::string, int> by_kind;  // text, admissible, won, load
  json examples = json::array();
};

void Record(DiffCounts& c, const std::string& kind, const env::alfred::TranscriptEpisode& episode,
            int t, const json& want, const std::string& got, bool* differed) {
  ++c.by_kind[kind];
  *differed = true;
  if (c.examples.size() < 8) {
    c.examples.push_back({{"kind", kind},
                          {"game", episode.game},
                          {"policy", episode.policy},
                          {"seed", episode.seed},
                          {"step", t},
                          {"real", want},
                          {"builtin", got}});
  }
}

// Compares one step's observation; returns false when the episode cannot go on.
void CompareStep(DiffCounts& c, env::alfred::AlfredGame& game, const std::string& text,
                 const env::alfred::TranscriptEpisode& episode, int t, bool* differed) {
  const json& want = episode.steps[t];
  ++c.steps;
  if (want["text"].get<std::string>() != text)
    Record(c, "text", episode, t, want["text"], text, differed);
  const std::vector<std::string>& admissible = game.AdmissibleCommands();
  if (want["admissible"].get<std::vector<std::string>>() != admissible) {
    Record(c, "admissible", episode, t, want["admissible"], json(admissible).dump(), differed);
  }
  if (want["won"].get<bool>() != game.won()) {
    Record(c, "won", episode, t, want["won"], game.won() ? "true" : "false", differed);
  }
}

}  // namespace

int EnvDiff(const Args& args) {
  ArgParser p(
      "env diff",
      "Replays transcripts of ALFWorld's own engine through the built-in engine's reading of "
      "the same game.tw-pddl files and counts the steps whose text, admissible commands or "
      "won differ.");
  p.AddRequired("transcripts", "JSON lines written by env/alfworld/record_transcripts.py");
  p.AddRequired("data", "the ALFWorld data folder the transcripts were recorded on");
  p.AddBool("json", "print JSON");
  int code = 0;
  if (!ParseOrExit(p, args, &code)) return code;
  absl::StatusOr<std::vector<env::alfred::TranscriptEpisode>> episodes =
      env::alfred::ReadTranscripts(p.GetString("transcripts"), p.GetString("data"));
  if (!episodes.ok()) return Fail(episodes.status());
  DiffCounts c;
  absl::flat_hash_map<std::string, std::unique_ptr<env::alfred::AlfredGame>> games;
  for (const env::alfred::TranscriptEpisode& episode : *episodes) {
    ++c.episodes;
    auto& game = games[episode.GameKey()];
    bool differed = false;
    if (game == nullptr) {
      absl::StatusOr<env::alfred::Problem> problem = env::alfred::LoadTwPddl(episode.game_file);
      if (!problem.ok()) {
        Record(c, "load", episode, 0, "loaded", std::string(problem.status().message()), &differed);
        ++c.episodes_differing;
        games.erase(episode.GameKey());
        continue;
      }
      // Transcripts of patched (2.1.3) play name their version; the file itself is 2.1.1.
      game = std::make_unique<env::alfred::AlfredGame>(*std::move(problem), episode.version);
    }
    CompareStep(c, *game, game->Reset(), episode, 0, &differed);
    for (size_t t = 1; t < episode.steps.size(); ++t) {
      const std::string& text = game->Step(episode.steps[t]["command"].get<std::string>());
      CompareStep(c, *game, text, episode, static_cast<int>(t), &differed);
    }
    c.episodes_differing += differed;
  }
  json out = {{"episodes", c.episodes},
              {"episodes_differing", c.episodes_differing},
              {"steps", c.steps},
              {"mismatches", c.by_kind},
              {"examples", c.examples}};
  if (p.GetBool("json")) {
    std::cout << out.dump(1) << "\n";
  } else {
    std::cout << absl::StrFormat("%d episodes (%d steps) replayed; %d differ\n", c.episodes,
                                 c.steps, c.episodes_differing);
    for (const auto& [kind, n] : c.by_kind)
      std::cout << absl::StrFormat("  %-11s %d steps\n", kind, n);
    for (const json& e : c.examples) std::cout << "  e.g. " << e.dump() << "\n";
  }
  return c.episodes_differing == 0 ? 0 : 1;
}

}  // namespace viper::cli
