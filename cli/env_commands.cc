#include <filesystem>
#include <iostream>
#include <set>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "cli/commands.h"
#include "env/service/env_source.h"
#include "env/game.h"
#include "env/household_env.h"
#include "env/renderer.h"
#include "env/rollout.h"
#include "nlohmann/json.hpp"

namespace viper::cli {

using env::Catalog;
using nlohmann::json;

int EnvStats(const Args& args) {
  ArgParser p("env stats", "Counts games by task type and room type, floor plans per split, and checks that "
                           "no held-out (valid_unseen) floor plan occurs in train.");
  p.AddRequired("split", "train, valid_seen or valid_unseen");
  p.AddBool("json", "print JSON");
  AddEnvFlags(p);
  int code = 0;
  if (!ParseOrExit(p, args, &code)) return code;
  auto options = EnvOptionsFromFlags(p);
  if (!options.ok()) return Fail(options.status());
  auto split = env::ParseSplit(p.GetString("split"));
  if (!split.ok()) return Fail(split.status());

  auto plans_of = [&](env::Split s, json* per_task, json* per_room, int* total) -> absl::StatusOr<std::set<int>> {
    auto set = env::GameSet::Create(s, options->seed);
    if (!set.ok()) return set.status();
    std::set<int> plans;
    for (int i = 0; i < set->size(); ++i) {
      auto game = set->Generate(i);
      if (!game.ok()) return game.status();
      plans.insert(game->plan->number);
      if (per_task) (*per_task)[std::string(env::TaskTypeName(game->task.type))] =
          (*per_task).value(std::string(env::TaskTypeName(game->task.type)), 0) + 1;
      if (per_room) (*per_room)[std::string(env::RoomTypeName(game->plan->room))] =
          (*per_room).value(std::string(env::RoomTypeName(game->plan->room)), 0) + 1;
    }
    if (total) *total = set->size();
    return plans;
  };
  json per_task = json::object(), per_room = json::object();
  int total = 0;
  auto plans = plans_of(*split, &per_task, &per_room, &total);
  if (!plans.ok()) return Fail(plans.status());
  json sizes = json::object();
  std::set<int> train_plans, unseen_plans;
  for (int s = 0; s < env::kNumSplits; ++s) {
    int n = 0;
    auto sp = plans_of(static_cast<env::Split>(s), nullptr, nullptr, &n);
    if (!sp.ok()) return Fail(sp.status());
    sizes[std::string(env::SplitName(static_cast<env::Split>(s)))] = n;
    if (s == static_cast<int>(env::Split::kTrain)) train_plans = *sp;
    if (s == static_cast<int>(env::Split::kValidUnseen)) unseen_plans = *sp;
  }
  std::vector<int> overlap;
  for (int f : unseen_plans) if (train_plans.count(f)) overlap.push_back(f);
  json out = {{"split", p.GetString("split")},
              {"seed", options->seed},
              {"games", total},
              {"per_task", per_task},
              {"per_room_type", per_room},
              {"floor_plans", std::vector<int>(plans->begin(), plans->end())},
              {"num_floor_plans", plans->size()},
              {"split_sizes", sizes},
              {"valid_unseen_floor_plans_in_train", overlap}};
  if (p.GetBool("json")) {
    std::cout << out.dump(1) << "\n";
    return 0;
  }
  std::cout << absl::StrFormat("split %s: %d games (seed %d)\n", p.GetString("split"), total, options->seed);
  for (env::TaskType t : env::kAllTaskTypes) {
    std::cout << absl::StrFormat("  %-32s %5d\n", env::TaskTypeName(t), per_task.value(std::string(env::TaskTypeName(t)), 0));
  }
  for (const auto& [room, n] : per_room.items()) std::cout << absl::StrFormat("  room %-27s %5d\n", room, n.get<int>());
  std::cout << absl::StrFormat("  floor plans used: %d\n", plans->size());
  std::cout << absl::StrFormat("split sizes: train %d, valid_seen %d, valid_unseen %d\n", sizes["train"].get<int>(),
                               sizes["valid_seen"].get<int>(), sizes["valid_unseen"].get<int>());
  std::cout << "valid_unseen floor plans that occur in train: " << (overlap.empty() ? "none" : json(overlap).dump()) << "\n";
  return 0;
}

int EnvPlay(const Args& args) {
  ArgParser p("env play", "Plays a game interactively: prints the text observation and the admissible "
                          "commands, reads a command per line from stdin ('quit' ends), and saves the frame "
                          "of every step as PNG.");
  p.AddRequired("split", "train, valid_seen or valid_unseen");
  p.AddInt("game", 0, "game index within the split");
  p.AddString("out", "play_frames", "folder for the PNG frames");
  p.AddBool("expert", "let the expert suggest each command (shown as 'expert:')");
  AddEnvFlags(p);
  int code = 0;
  if (!ParseOrExit(p, args, &code)) return code;
  auto options = EnvOptionsFromFlags(p);
  if (!options.ok()) return Fail(options.status());
  auto split = env::ParseSplit(p.GetString("split"));
  if (!split.ok()) return Fail(split.status());
  auto set = env::GameSet::Create(*split, options->seed);
  if (!set.ok()) return Fail(set.status());
  auto game = set->Generate(static_cast<int>(p.GetInt("game")));
  if (!game.ok()) return Fail(game.status());
  std::error_code ec;
  std::filesystem::create_directories(p.GetString("out"), ec);
  if (ec) return Fail(absl::InvalidArgumentError(absl::StrCat("cannot create --out ", p.GetString("out"), ": ", ec.message())));

  env::HouseholdEnv household(*options);
  env::Renderer renderer(options->image_size);
  std::cout << "game: " << game->name << "\n\n" << household.Reset(*game) << "\n";
  while (true) {
    const env::Frame frame = renderer.Render(household);
    const std::string png = absl::StrFormat("%s/step_%03d.png", p.GetString("out"), household.steps());
    if (absl::Status s = env::WritePng(frame.rgb, png); !s.ok()) return Fail(s);
    std::cout << "\n[frame " << png << "] " << frame.description << "\n";
    if (household.done()) break;
    std::cout << "admissible commands:\n";
    for (const auto& c : household.AdmissibleCommands()) std::cout << "  " << c << "\n";
    std::cout << "> " << std::flush;
    std::string line;
    if (!std::getline(std::cin, line) || line == "quit" || line == "exit") break;
    const env::StepResult r = household.Step(line);
    std::cout << *r.observation << "\n";
    if (r.done) std::cout << (r.won ? "\n*** task completed (reward 1) ***\n" : "\n*** episode over ***\n");
  }
  std::cout << absl::StrFormat("steps %d, won %s\n", household.steps(), household.won() ? "yes" : "no");
  return 0;
}

namespace {

// Frames of the env's expert episodes (expert_action) from any env source: a few per game.
absl::StatusOr<std::pair<std::vector<cv::Mat>, std::vector<std::string>>> FramesFromEnvSource(
    const env::EnvOptions& options, env::Split split, int wanted) {
  absl::StatusOr<std::unique_ptr<env::BatchedEnv>> envs = env::OpenEnvs(options.source, 1, "contact-sheet");
  if (!envs.ok()) return envs.status();
  absl::StatusOr<std::vector<env::GameInfo>> games = (*envs)->ListGames(split, options.seed);
  if (!games.ok()) return games.status();
  std::vector<cv::Mat> frames;
  std::vector<std::string> captions;
  env::EnvOptions eo = options;
  eo.render = true;
  for (int g = 0; g < static_cast<int>(games->size()) && static_cast<int>(frames.size()) < wanted; ++g) {
    absl::StatusOr<std::vector<env::EnvObservation>> obs = (*envs)->Reset({{0, split, g, eo}});
    if (!obs.ok()) return obs.status();
    int taken = 0;
    for (int t = 0; taken < 3 && static_cast<int>(frames.size()) < wanted; ++t) {
      const env::EnvObservation& o = (*obs)[0];
      if (o.frame.has_value() && t % 2 == 0 && (t > 0 || g == 0)) {
        cv::Mat rgb(o.frame->height, o.frame->width, CV_8UC3, const_cast<char*>(o.frame->rgb.data()));
        frames.push_back(rgb.clone());
        captions.push_back(o.frame->description);
        ++taken;
      }
      if (o.done || o.expert_action.empty()) break;
      obs = (*envs)->Step({{0, o.expert_action}});
      if (!obs.ok()) return obs.status();
    }
  }
  return std::make_pair(std::move(frames), std::move(captions));
}

}  // namespace

int EnvContactSheet(const Args& args) {
  ArgParser p("env contact-sheet", "Renders frames from expert episodes (several games, several steps each) "
                                   "into one PNG grid with the ground-truth description under each frame.");
  p.AddString("split", "valid_unseen", "split to draw games from");
  p.AddInt("frames", 16, "number of frames");
  p.AddInt("cell", 300, "cell size in pixels (frames are rendered at --image-size then scaled)");
  p.AddString("out", "contact_sheet.png", "output PNG");
  AddEnvFlags(p);
  int code = 0;
  if (!ParseOrExit(p, args, &code)) return code;
  auto options = EnvOptionsFromFlags(p);
  if (!options.ok()) return Fail(options.status());
  auto split = env::ParseSplit(p.GetString("split"));
  if (!split.ok()) return Fail(split.status());
  const int wanted = static_cast<int>(p.GetInt("frames"));
  if (wanted < 1 || wanted > 256) return Fail(absl::InvalidArgumentError("--frames must be in 1..256"));
  if (!options->source.data.empty() || options->source.remote()) {
    absl::StatusOr<std::pair<std::vector<cv::Mat>, std::vector<std::string>>> drawn =
        FramesFromEnvSource(*options, *split, wanted);
    if (!drawn.ok()) return Fail(drawn.status());
    cv::Mat sheet = env::ContactSheet(drawn->first, drawn->second, 4, static_cast<int>(p.GetInt("cell")));
    if (absl::Status st = env::WritePng(sheet, p.GetString("out")); !st.ok()) return Fail(st);
    std::cout << "wrote " << p.GetString("out") << " (" << drawn->first.size() << " frames)\n";
    return 0;
  }
  auto set = env::GameSet::Create(*split, options->seed);
  if (!set.ok()) return Fail(set.status());
  env::HouseholdEnv household(*options);
  env::Renderer renderer(options->image_size);
  std::vector<cv::Mat> frames;
  std::vector<std::string> captions;
  for (int g = 0; g < set->size() && static_cast<int>(frames.size()) < wanted; ++g) {
    auto game = set->Generate(g);
    if (!game.ok()) return Fail(game.status());
    int taken = 0;
    auto status = env::RunExpertEpisode(household, *game, &renderer, [&](const env::RolloutStep& s) {
      // A few frames per episode, skipping the room overview after the first game.
      if (static_cast<int>(frames.size()) >= wanted || taken >= 3 || (s.t == 0 && g > 0) || s.t % 2 == 1) return;
      frames.push_back(s.frame->rgb.clone());
      captions.push_back(s.frame->description);
      ++taken;
    });
    if (!status.ok()) return Fail(status.status());
  }
  const int cols = 4;
  cv::Mat sheet = env::ContactSheet(frames, captions, cols, static_cast<int>(p.GetInt("cell")));
  if (absl::Status s = env::WritePng(sheet, p.GetString("out")); !s.ok()) return Fail(s);
  std::cout << "wrote " << p.GetString("out") << " (" << frames.size() << " frames)\n";
  return 0;
}

}  // namespace viper::cli
