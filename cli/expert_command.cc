#include <array>
#include <filesystem>
#include <fstream>
#include <functional>
#include <iostream>
#include <string>

#include "absl/strings/str_format.h"
#include "cli/commands.h"
#include "absl/container/flat_hash_map.h"
#include "env/alfred/transcripts.h"
#include "env/game.h"
#include "env/renderer.h"
#include "env/rollout.h"
#include "env/service/env_source.h"
#include "nlohmann/json.hpp"

namespace viper::cli {

using nlohmann::json;

namespace {

struct TaskTally {
  int games = 0, won = 0;
  long steps = 0, won_steps = 0;

  void Add(const env::EpisodeSummary& summary) {
    ++games;
    steps += summary.steps;
    if (summary.won) {
      ++won;
      won_steps += summary.steps;
    }
  }
};

absl::Status WriteJson(const std::string& path, const json& j) {
  const std::string tmp = path + ".tmp";
  {
    std::ofstream out(tmp);
    if (!out) return absl::InternalError(absl::StrCat("cannot write ", tmp));
    out << j.dump(1) << "\n";
    if (!out) return absl::InternalError(absl::StrCat("write failed: ", tmp));
  }
  std::error_code ec;
  std::filesystem::rename(tmp, path, ec);
  if (ec) return absl::InternalError(absl::StrCat("cannot rename ", tmp, ": ", ec.message()));
  return absl::OkStatus();
}

using TaskTallies = std::array<TaskTally, env::kNumTaskTypes>;

constexpr char kExpertSummary[] =
    "Plays the rule-based expert on a split and reports success and mean length per task type. "
    "With --out, writes demonstrations: per episode a folder with the frames (PNG) and "
    "episode.json (goal, text observation, ground-truth description, admissible commands and the "
    "expert action per step), plus manifest.json.";

void AddExpertFlags(ArgParser& p) {
  p.AddRequired("split", "train, valid_seen or valid_unseen");
  p.AddInt("limit", 0, "play only the first N games (0 = all)");
  p.AddString("out", "", "folder to write demonstrations to");
  p.AddString("transcripts", "",
              "replay the expert episodes of these ALFWorld-engine transcripts "
              "(record_transcripts.py) instead of playing the rule-based expert; needs --env-data");
  p.AddBool("json", "print JSON");
  AddEnvFlags(p);
}

absl::Status CreateOutDir(const std::string& out_dir) {
  if (out_dir.empty()) return absl::OkStatus();
  std::error_code ec;
  std::filesystem::create_directories(out_dir, ec);
  if (ec) {
    return absl::InvalidArgumentError(
        absl::StrCat("cannot create --out ", out_dir, ": ", ec.message()));
  }
  return absl::OkStatus();
}

// What the command plays with, and where demonstrations go (nowhere when out_dir is empty).
struct ExpertRun {
  const env::EnvOptions& options;
  env::Split split;
  int games;
  std::string out_dir;
  // Recorded expert episodes to replay instead (game name -> commands); null: the env's expert.
  const absl::flat_hash_map<std::string, std::vector<std::string>>* replay = nullptr;
};

// One episode's demonstration as it is played: a PNG per step and the steps for episode.json.
struct DemoRecording {
  std::string episode_dir;  // relative to out_dir
  json steps = json::array();
  absl::Status write_status;  // the first PNG that failed; later frames are not written
};

// Writes the episode's episode.json and adds its line to the manifest.
absl::Status WriteEpisode(const ExpertRun& run, int index, const std::string& game_name,
                          const std::string& task_type, const std::string& goal,
                          const env::EpisodeSummary& summary, const DemoRecording& rec,
                          json* manifest_episodes) {
  json episode = {
      {"format", "viper-demo/1"}, {"game", game_name},       {"split", env::SplitName(run.split)},
      {"index", index},           {"task_type", task_type},  {"goal", goal},
      {"won", summary.won},       {"length", summary.steps}, {"steps", rec.steps}};
  if (absl::Status s = WriteJson(run.out_dir + "/" + rec.episode_dir + "/episode.json", episode);
      !s.ok()) {
    return s;
  }
  manifest_episodes->push_back({{"dir", rec.episode_dir},
                                {"game", game_name},
                                {"task_type", task_type},
                                {"won", summary.won},
                                {"length", summary.steps}});
  return absl::OkStatus();
}

// Plays the games in order through the env source (the built-in games or real game files in
// this process, or an EnvService), counting per task type: the env's own expert (expert_action)
// plays, and frames come from the source when it renders. With out_dir, writes each
// demonstration and collects the manifest's episodes into `manifest_episodes`.
absl::StatusOr<TaskTallies> PlayGames(const ExpertRun& run, env::BatchedEnv& envs,
                                      const std::vector<env::GameInfo>& games,
                                      json* manifest_episodes) {
  const bool record = !run.out_dir.empty();
  env::EnvOptions eo = run.options;
  eo.render = record && eo.render;
  TaskTallies tally{};
  for (int i = 0; i < run.games; ++i) {
    // Replaying: only the games the recording has, each with its recorded commands.
    const std::vector<std::string>* replay = nullptr;
    if (run.replay != nullptr) {
      const auto it = run.replay->find(games[i].name);
      if (it == run.replay->end()) continue;
      replay = &it->second;
    }
    auto next_action = [&](const env::EnvObservation& o) -> std::string {
      if (replay == nullptr) return o.expert_action;
      return o.steps < static_cast<int>(replay->size()) ? (*replay)[o.steps] : "";
    };
    absl::StatusOr<std::vector<env::EnvObservation>> obs = envs.Reset({{0, run.split, i, eo}});
    if (!obs.ok()) return obs.status();
    DemoRecording rec;
    rec.episode_dir = absl::StrFormat("%s_%04d", env::SplitName(run.split), i);
    if (record) std::filesystem::create_directories(run.out_dir + "/" + rec.episode_dir);
    env::EnvObservation o = (*obs)[0];
    const std::string goal = o.goal;
    while (!o.done && !next_action(o).empty()) {
      if (record) {
        const std::string frame_name = absl::StrFormat("frame_%03d.png", o.steps);
        json step = {{"t", o.steps},
                     {"observation", o.text},
                     {"admissible", o.admissible_commands},
                     {"action", next_action(o)}};
        if (o.frame.has_value()) {
          cv::Mat rgb(o.frame->height, o.frame->width, CV_8UC3, o.frame->rgb.data());
          if (absl::Status s =
                  env::WritePng(rgb, run.out_dir + "/" + rec.episode_dir + "/" + frame_name);
              !s.ok()) {
            return s;
          }
          step["frame"] = frame_name;
          step["description"] = o.frame->description;
        }
        rec.steps.push_back(std::move(step));
      }
      obs = envs.Step({{0, next_action(o)}});
      if (!obs.ok()) return obs.status();
      o = (*obs)[0];
      if (record) {
        rec.steps.back()["reward"] = o.reward;
        rec.steps.back()["done"] = o.done;
      }
    }
    const env::EpisodeSummary summary{o.won, o.steps};
    env::TaskType type;
    if (!env::ParseTaskType(o.task_type, &type)) {
      return absl::DataLossError(absl::StrCat("the env sent task type '", o.task_type, "'"));
    }
    tally[static_cast<int>(type)].Add(summary);
    if (record) {
      if (absl::Status s = WriteEpisode(run, i, games[i].name, o.task_type, goal, summary, rec,
                                        manifest_episodes);
          !s.ok()) {
        return s;
      }
    }
  }
  return tally;
}

// The commands of every expert episode in a transcript file, by game name.
absl::Status ReadExpertCommands(const std::string& path, const std::string& data,
                                env::DataVersion version,
                                absl::flat_hash_map<std::string, std::vector<std::string>>* out) {
  const env::alfred::GrammarVersion grammar = version == env::DataVersion::k2_1_1
                                                  ? env::alfred::GrammarVersion::k2_1_1
                                                  : env::alfred::GrammarVersion::k2_1_2;
  absl::StatusOr<std::vector<env::alfred::TranscriptEpisode>> episodes =
      env::alfred::ReadTranscripts(path, data);
  if (!episodes.ok()) return episodes.status();
  for (const env::alfred::TranscriptEpisode& e : *episodes) {
    if (e.policy != "expert" || e.version != grammar) continue;
    std::vector<std::string>& commands = (*out)[e.game];
    commands.clear();
    for (size_t t = 1; t < e.steps.size(); ++t) commands.push_back(e.steps[t]["command"].get<std::string>());
  }
  return absl::OkStatus();
}

TaskTally Total(const TaskTallies& tally) {
  TaskTally all;
  for (const TaskTally& t : tally) {
    all.games += t.games;
    all.won += t.won;
    all.steps += t.steps;
    all.won_steps += t.won_steps;
  }
  return all;
}

// num / den, or 0 for no games.
double Ratio(double num, int den) { return den ? num / den : 0.0; }

// The printed summary (--json): the totals and per_task, one entry per task type.
json SummaryJson(const ExpertRun& run, const TaskTallies& tally) {
  json per_task = json::object();
  for (env::TaskType tt : env::kAllTaskTypes) {
    const TaskTally& t = tally[static_cast<int>(tt)];
    per_task[std::string(env::TaskTypeName(tt))] = {
        {"games", t.games},
        {"solved", t.won},
        {"success", Ratio(t.won, t.games)},
        {"mean_length", Ratio(t.steps, t.games)},
        {"mean_length_solved", Ratio(t.won_steps, t.won)}};
  }
  const TaskTally all = Total(tally);
  return {{"split", env::SplitName(run.split)},
          {"seed", run.options.seed},
          {"games", all.games},
          {"solved", all.won},
          {"success", Ratio(all.won, all.games)},
          {"mean_length", Ratio(all.steps, all.games)},
          {"episode_cap", run.options.episode_cap},
          {"per_task", per_task}};
}

absl::Status WriteManifest(const ExpertRun& run, const json& manifest_episodes) {
  json manifest = {{"format", "viper-demos/1"},
                   {"split", env::SplitName(run.split)},
                   {"seed", run.options.seed},
                   {"data_version", env::DataVersionName(run.options.data_version)},
                   {"image_size", run.options.image_size},
                   {"episode_cap", run.options.episode_cap},
                   {"episodes", manifest_episodes}};
  return WriteJson(run.out_dir + "/manifest.json", manifest);
}

void PrintSummaryTable(const ExpertRun& run, const json& summary) {
  const json& per_task = summary["per_task"];
  std::cout << absl::StrFormat("expert on %s (%d games):\n", env::SplitName(run.split),
                               summary["games"].get<int>());
  std::cout << absl::StrFormat("  %-32s %6s %8s %8s\n", "task", "games", "success", "length");
  for (env::TaskType tt : env::kAllTaskTypes) {
    const json& t = per_task[std::string(env::TaskTypeName(tt))];
    std::cout << absl::StrFormat("  %-32s %6d %8.3f %8.1f\n", env::TaskTypeName(tt),
                                 t["games"].get<int>(), t["success"].get<double>(),
                                 t["mean_length"].get<double>());
  }
  std::cout << absl::StrFormat("  %-32s %6d %8.3f %8.1f\n", "all", summary["games"].get<int>(),
                               summary["success"].get<double>(),
                               summary["mean_length"].get<double>());
  if (!run.out_dir.empty()) std::cout << "demonstrations written to " << run.out_dir << "\n";
}

}  // namespace

int Expert(const Args& args) {
  ArgParser p("expert", kExpertSummary);
  AddExpertFlags(p);
  int code = 0;
  if (!ParseOrExit(p, args, &code)) return code;
  auto options = EnvOptionsFromFlags(p);
  if (!options.ok()) return Fail(options.status());
  auto split = env::ParseSplit(p.GetString("split"));
  if (!split.ok()) return Fail(split.status());
  if (p.GetInt("limit") < 0) return Fail(absl::InvalidArgumentError("--limit must be >= 0"));
  // The games and the expert are the env source's: the same engine BC and evaluation play.
  absl::StatusOr<std::unique_ptr<env::BatchedEnv>> envs = env::OpenEnvs(options->source, 1, "expert");
  if (!envs.ok()) return Fail(envs.status());
  absl::StatusOr<std::vector<env::GameInfo>> games = (*envs)->ListGames(*split, options->seed);
  if (!games.ok()) return Fail(games.status());
  const int n = static_cast<int>(games->size());
  const int count = p.GetInt("limit") == 0 ? n : std::min<int>(n, p.GetInt("limit"));
  absl::flat_hash_map<std::string, std::vector<std::string>> replay;
  if (!p.GetString("transcripts").empty()) {
    if (options->source.data.empty()) {
      return Fail(absl::InvalidArgumentError("--transcripts needs --env-data: the games they were recorded on"));
    }
    absl::Status s = ReadExpertCommands(p.GetString("transcripts"), options->source.data,
                                       options->data_version, &replay);
    if (!s.ok()) return Fail(s);
  }
  ExpertRun run{*options, *split, count, p.GetString("out")};
  if (!replay.empty() || !p.GetString("transcripts").empty()) run.replay = &replay;
  if (absl::Status s = CreateOutDir(run.out_dir); !s.ok()) return Fail(s);

  json manifest_episodes = json::array();
  auto tally = PlayGames(run, **envs, *games, &manifest_episodes);
  if (!tally.ok()) return Fail(tally.status());
  const json summary = SummaryJson(run, *tally);
  if (!run.out_dir.empty()) {
    if (absl::Status s = WriteManifest(run, manifest_episodes); !s.ok()) return Fail(s);
  }
  if (p.GetBool("json")) {
    std::cout << summary.dump(1) << "\n";
    return 0;
  }
  PrintSummaryTable(run, summary);
  return 0;
}

}  // namespace viper::cli
