// `viper bench alfred`: the built-in engine against ALFWorld's own engine on the same real games
// and the same command sequences (transcripts recorded from the real engine), in one run.
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <memory>

#include "absl/container/flat_hash_map.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "bench/bench_commands.h"
#include "env/alfred/alfred_game.h"
#include "env/alfred/transcripts.h"
#include "env/service/env_source.h"
#include "nlohmann/json.hpp"

namespace viper::bench {
namespace {

using nlohmann::json;
using Clock = std::chrono::steady_clock;

double Seconds(Clock::time_point since) {
  return std::chrono::duration<double>(Clock::now() - since).count();
}

struct Episode {
  env::alfred::AlfredGame* game = nullptr;
  std::vector<std::string> commands;
};

absl::StatusOr<json> RunRealEngine(const std::string& data, const std::string& transcripts,
                                   int episodes) {
  const std::string command =
      absl::StrCat(env::AlfworldPython(), " -W ignore ",
                   std::filesystem::path(env::AlfworldServiceScript()).parent_path().string(),
                   "/replay_speed.py --data '", data, "' --transcripts '", transcripts,
                   "' --episodes ", episodes);
  FILE* pipe = popen(command.c_str(), "r");
  if (pipe == nullptr) return absl::InternalError(absl::StrCat("cannot run ", command));
  std::string out;
  char buffer[4096];
  while (size_t n = fread(buffer, 1, sizeof buffer, pipe)) out.append(buffer, n);
  const int status = pclose(pipe);
  json j = json::parse(out, nullptr, false);
  if (status != 0 || j.is_discarded()) {
    return absl::InternalError(
        absl::StrCat("the real engine's replay failed (", command, "): ", out));
  }
  return j;
}

}  // namespace

int BenchAlfred(const Args& args) {
  ArgParser p(
      "bench alfred",
      "Single-thread steps/s of the built-in engine on real ALFWorld games against ALFWorld's own "
      "engine replaying the same command sequences (each step includes the admissible commands).");
  p.AddRequired("data", "the ALFWorld data folder");
  p.AddRequired("transcripts",
                "transcripts of the real engine (record_transcripts.py) on those games");
  p.AddDouble("seconds", 3.0, "how long the built-in engine replays (looping over the episodes)");
  p.AddInt("real-episodes", 8, "episodes the real engine replays (it runs ~10 steps/s)");
  p.AddBool("json", "print JSON");
  int code = 0;
  if (!ParseOrExit(p, args, &code)) return code;
  const std::string data = p.GetString("data");
  absl::StatusOr<std::vector<env::alfred::TranscriptEpisode>> transcripts =
      env::alfred::ReadTranscripts(p.GetString("transcripts"), data);
  if (!transcripts.ok()) return Fail(transcripts.status());
  absl::flat_hash_map<std::string, std::unique_ptr<env::alfred::AlfredGame>> games;
  std::vector<Episode> episodes;
  double parse_seconds = 0;
  for (const env::alfred::TranscriptEpisode& e : *transcripts) {
    auto& game = games[e.GameKey()];
    if (game == nullptr) {
      const auto t = Clock::now();
      absl::StatusOr<env::alfred::Problem> problem = env::alfred::LoadTwPddl(e.game_file);
      if (!problem.ok()) return Fail(problem.status());
      game = std::make_unique<env::alfred::AlfredGame>(*std::move(problem), e.version);
      parse_seconds += Seconds(t);
    }
    Episode episode{game.get(), {}};
    for (size_t t = 1; t < e.steps.size(); ++t) episode.commands.push_back(e.steps[t]["command"]);
    episodes.push_back(std::move(episode));
  }
  if (episodes.empty()) return Fail(absl::InvalidArgumentError("--transcripts holds no episodes"));
  long steps = 0, resets = 0;
  size_t checksum = 0;
  const auto start = Clock::now();
  double elapsed = 0;
  while (elapsed < p.GetDouble("seconds")) {
    for (const Episode& e : episodes) {
      checksum += e.game->Reset().size();
      ++resets;
      for (const std::string& c : e.commands) {
        checksum += e.game->Step(c).size() + e.game->AdmissibleCommands().size();
        ++steps;
      }
    }
    elapsed = Seconds(start);
  }
  const double builtin_steps_per_s = steps / elapsed;
  absl::StatusOr<json> real =
      RunRealEngine(data, p.GetString("transcripts"), static_cast<int>(p.GetInt("real-episodes")));
  if (!real.ok()) return Fail(real.status());
  const double real_steps_per_s = (*real)["steps_per_s"].get<double>();
  json out = {{"games", games.size()},
              {"episodes", episodes.size()},
              {"builtin",
               {{"steps", steps},
                {"resets", resets},
                {"seconds", elapsed},
                {"steps_per_s", builtin_steps_per_s},
                {"parse_ms_per_game", 1e3 * parse_seconds / games.size()}}},
              {"real", *real},
              {"ratio_steps_per_s", builtin_steps_per_s / real_steps_per_s},
              {"checksum", checksum}};
  if (p.GetBool("json")) {
    std::cout << out.dump(1) << "\n";
  } else {
    std::cout << absl::StrFormat(
        "built-in engine: %.0f steps/s on %d real games (%.2f ms to read a game)\n"
        "ALFWorld's engine: %.1f steps/s on the same commands (%.2f s to load a game)\n"
        "ratio: %.0fx\n",
        builtin_steps_per_s, games.size(), 1e3 * parse_seconds / games.size(), real_steps_per_s,
        (*real)["load_seconds"].get<double>() / std::max(1, (*real)["loads"].get<int>()),
        builtin_steps_per_s / real_steps_per_s);
  }
  return 0;
}

}  // namespace viper::bench
