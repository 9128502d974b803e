// The built-in generator's games as ALFWorld problems (env/generated) and as RealGameBatch plays
// them: every game converts with ALFWorld's naming equal to the generator's; listings carry no
// hint of the goal object; frames are the household environment's frames of the same state.
// (alfworld_export_diff_test.sh checks the play itself against ALFWorld's engine.)
#include <cmath>
#include <iostream>
#include <string>
#include <vector>

#include "absl/strings/match.h"
#include "absl/strings/str_split.h"
#include "env/catalog.h"
#include "env/game.h"
#include "env/generated/alfred_problem.h"
#include "env/household_env.h"
#include "env/renderer.h"
#include "env/service/env_batch.h"
#include "env/service/game_source.h"
#include "env/service/real_game_batch.h"
#include "gtest/gtest.h"

namespace viper::env {
namespace {

TEST(GeneratedGamesTest, EveryGameOfEverySplitConverts) {
  for (Split split : {Split::kTrain, Split::kValidSeen, Split::kValidUnseen}) {
    absl::StatusOr<GameSet> set = GameSet::Create(split, kDefaultGenerationSeed);
    ASSERT_TRUE(set.ok());
    for (int i = 0; i < set->size(); ++i) {
      absl::StatusOr<Game> game = set->Generate(i);
      ASSERT_TRUE(game.ok());
      absl::StatusOr<alfred::Problem> problem = ToAlfredProblem(*game, alfred::GrammarVersion::k2_1_1);
      ASSERT_TRUE(problem.ok()) << problem.status();
      EXPECT_EQ(problem->count(alfred::Kind::kReceptacle), static_cast<int>(game->plan->receptacles.size()));
      EXPECT_EQ(problem->task, "Your task is to: " + game->task.goal + ".");
    }
  }
}

TEST(GeneratedGamesTest, WritesTheTaskParametersAlfworldsExpertReads) {
  absl::StatusOr<GameSet> set = GameSet::Create(Split::kValidSeen, kDefaultGenerationSeed);
  ASSERT_TRUE(set.ok());
  absl::StatusOr<Game> game = set->Generate(0);
  ASSERT_TRUE(game.ok());
  absl::StatusOr<AlfredGameText> text = WriteAlfredProblem(*game);
  ASSERT_TRUE(text.ok());
  EXPECT_EQ(text->traj_data["task_type"], std::string(TaskTypeName(game->task.type)));
  EXPECT_EQ(text->traj_data["pddl_params"]["object_target"],
            Catalog::Get().object(game->task.object_type).name);
  EXPECT_TRUE(absl::StrContains(text->pddl_problem, "(:goal"));
}

// The objects listed after "you see" in an arrival text, in order.
std::vector<std::string> Listed(const std::string& text) {
  const size_t at = text.find("you see ");
  if (at == std::string::npos) return {};
  std::string list = text.substr(at + 8);
  list = list.substr(0, list.find('.'));
  if (list == "nothing") return {};
  std::vector<std::string> out;
  for (absl::string_view item : absl::StrSplit(list, ", ")) {
    if (absl::ConsumePrefix(&item, "and ")) {}
    if (absl::ConsumePrefix(&item, "a ")) out.emplace_back(item);
  }
  return out;
}

struct ListingBias {
  double goal_first = 0;     // lists where a goal-type object comes first
  double expected = 0;       // the same if the order were random
  double variance = 0;
};

void Count(const std::vector<std::string>& listed, const std::string& goal_type, ListingBias* b) {
  int goal = 0;
  for (const std::string& name : listed) goal += absl::StartsWith(name, goal_type + " ");
  if (goal == 0 || goal == static_cast<int>(listed.size())) return;
  const double p = static_cast<double>(goal) / listed.size();
  b->goal_first += absl::StartsWith(listed[0], goal_type + " ");
  b->expected += p;
  b->variance += p * (1 - p);
}

// A policy must not find the goal object from where it stands in a list. The generator places the
// task objects first; played through env/alfred (lists in id order, ids drawn) that must not show,
// while the household engine's own listing (placement order) shows it, so the check can fail.
TEST(GeneratedGamesTest, ListsDoNotPointAtTheGoalObject) {
  const Catalog& cat = Catalog::Get();
  absl::StatusOr<GameSet> set = GameSet::Create(Split::kTrain, kDefaultGenerationSeed);
  ASSERT_TRUE(set.ok());
  RealGameBatch batch(std::make_shared<GeneratedGames>(), 1);
  ListingBias alfred, household;
  EnvOptions options;
  options.render = false;
  HouseholdEnv env(options);
  for (int i = 0; i < 400; ++i) {
    absl::StatusOr<Game> game = set->Generate(i);
    ASSERT_TRUE(game.ok());
    const std::string goal_type = cat.object(game->task.object_type).lower;
    auto obs = batch.Reset({{0, Split::kTrain, i, options}});
    ASSERT_TRUE(obs.ok()) << obs.status();
    env.Reset(*game);
    for (const ReceptacleInstance& r : game->plan->receptacles) {
      if (cat.receptacle(r.type).openable) continue;
      auto arrived = batch.Step({{0, "go to " + r.name}});
      ASSERT_TRUE(arrived.ok());
      Count(Listed(arrived->front().text), goal_type, &alfred);
      Count(Listed(*env.Step("go to " + r.name).observation), goal_type, &household);
    }
  }
  std::cout << "lists starting with a goal-type object: env/alfred " << alfred.goal_first << " (random order: "
            << alfred.expected << "), household engine " << household.goal_first << " (random order: "
            << household.expected << ")\n";
  ASSERT_GT(alfred.variance, 30);
  const double sd = std::sqrt(alfred.variance);
  EXPECT_LT(std::abs(alfred.goal_first - alfred.expected), 4 * sd)
      << alfred.goal_first << " lists start with a goal object; random order gives " << alfred.expected;
  EXPECT_GT(household.goal_first - household.expected, 4 * std::sqrt(household.variance))
      << "the household engine's placement order no longer shows the task object first";
}

TEST(GeneratedGamesTest, FramesAreTheHouseholdEnvironmentsFrames) {
  absl::StatusOr<GameSet> set = GameSet::Create(Split::kValidSeen, kDefaultGenerationSeed);
  ASSERT_TRUE(set.ok());
  RealGameBatch batch(std::make_shared<GeneratedGames>(), 1);
  EnvOptions options;
  options.render = true;
  for (int i = 0; i < 6; ++i) {
    absl::StatusOr<Game> game = set->Generate(i);
    ASSERT_TRUE(game.ok());
    auto obs = batch.Reset({{0, Split::kValidSeen, i, options}});
    ASSERT_TRUE(obs.ok()) << obs.status();
    HouseholdEnv env(options);
    env.Reset(*game);
    Renderer renderer(options.image_size);
    const std::string& first = game->plan->receptacles.front().name;
    auto stepped = batch.Step({{0, "go to " + first}});
    ASSERT_TRUE(stepped.ok());
    env.Step("go to " + first);
    ASSERT_TRUE(stepped->front().frame.has_value());
    EXPECT_EQ(stepped->front().frame->description, ToEnvFrame(renderer.Render(env)).description);
    EXPECT_EQ(stepped->front().frame->rgb, ToEnvFrame(renderer.Render(env)).rgb);
  }
}

TEST(GeneratedGamesTest, UnknownSplitAndIndexAreRefused) {
  RealGameBatch batch(std::make_shared<GeneratedGames>(), 1);
  auto obs = batch.Reset({{0, Split::kValidSeen, 140, EnvOptions{}}});
  ASSERT_FALSE(obs.ok());
  EXPECT_TRUE(absl::StrContains(obs.status().message(), "out of range")) << obs.status();
}

}  // namespace
}  // namespace viper::env
