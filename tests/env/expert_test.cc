#include "env/expert.h"

#include "env/rollout.h"
#include "gtest/gtest.h"

namespace viper::env {
namespace {

TEST(ParseGoalTest, EveryTemplate) {
  auto g = ParseGoal("put a clean mug in coffeemachine");
  ASSERT_TRUE(g.ok());
  EXPECT_EQ(g->type, TaskType::kClean);
  EXPECT_EQ(g->object, "mug");
  EXPECT_EQ(g->destination, "coffeemachine");
  g = ParseGoal("find two pillow and put them in sofa");
  ASSERT_TRUE(g.ok());
  EXPECT_EQ(g->type, TaskType::kPickTwo);
  g = ParseGoal("examine the book with the desklamp");
  ASSERT_TRUE(g.ok());
  EXPECT_EQ(g->type, TaskType::kLookInLight);
  EXPECT_EQ(g->destination, "desklamp");
  EXPECT_FALSE(ParseGoal("dance the tango").ok());
}

TEST(ExpertTest, RejectsMalformedWelcome) {
  EXPECT_FALSE(Expert::Create("hello", DataVersion::k2_1_1).ok());
  EXPECT_FALSE(Expert::Create("Your task is to: put a mug in sofa.", DataVersion::k2_1_1).ok());
}

// The bar: >= 0.95 success per task type on train, >= 0.9 on valid_unseen, mean length <= 25,
// within 50 steps: scenes as large as ALFWorld's (a kitchen has ~14 cabinets to search) take the
// expert past the paper's 30 steps in ~8% of games. A slice of each split keeps the test quick;
// `viper expert` runs all.
void CheckSplit(Split split, int games, double min_success) {
  EnvOptions options;
  options.episode_cap = 50;
  HouseholdEnv env(options);
  auto set = GameSet::Create(split, kDefaultGenerationSeed);
  std::array<int, kNumTaskTypes> n{}, won{};
  long steps = 0;
  for (int i = 0; i < games && i < set->size(); ++i) {
    auto s = RunExpertEpisode(env, *set->Generate(i), nullptr, {});
    ASSERT_TRUE(s.ok());
    ++n[static_cast<int>(set->task_of(i))];
    won[static_cast<int>(set->task_of(i))] += s->won;
    steps += s->steps;
    EXPECT_LE(s->steps, 50);
  }
  for (int t = 0; t < kNumTaskTypes; ++t) {
    ASSERT_GT(n[t], 0);
    EXPECT_GE(static_cast<double>(won[t]) / n[t], min_success) << TaskTypeName(static_cast<TaskType>(t));
  }
  EXPECT_LE(static_cast<double>(steps) / games, 25.0);
}

TEST(ExpertTest, SolvesTrainGames) { CheckSplit(Split::kTrain, 600, 0.95); }
TEST(ExpertTest, SolvesUnseenGames) { CheckSplit(Split::kValidUnseen, 134, 0.9); }

TEST(ExpertTest, TakesTheLowestNumberedTargetWhereItStands) {
  // The listing order is the game's internal object order; the expert must not depend on it, so
  // that a policy reading the same view can imitate the choice.
  auto e = Expert::Create(
      "-= Welcome to TextWorld, ALFRED! =-\n\nYou are in the middle of a room. Looking quickly around you, you "
      "see a countertop 1, a countertop 2, and a fridge 1.\n\nYour task is to: put some apple on fridge.",
      DataVersion::k2_1_1);
  ASSERT_TRUE(e.ok()) << e.status();
  e->Observe("go to countertop 2", "You arrive at countertop 2. On the countertop 2, you see a apple 3, a knife 1, and a apple 2.");
  EXPECT_EQ(e->NextAction(), "take apple 2 from countertop 2");
  // Seen elsewhere but not here: go back to the first place listed that has one.
  e->Observe("go to countertop 1", "You arrive at countertop 1. On the countertop 1, you see a bread 1.");
  EXPECT_EQ(e->NextAction(), "go to countertop 2");
}

TEST(ExpertTest, ActsOnlyOnObservations) {
  // Two games with the same welcome text and feedback must get the same actions: the expert is
  // a function of the text it saw, so feeding it a transcript replays its choices.
  HouseholdEnv env;
  auto set = GameSet::Create(Split::kTrain, 4);
  const Game game = *set->Generate(3);
  std::vector<std::pair<std::string, std::string>> transcript;
  const std::string welcome = env.Reset(game);
  auto live = Expert::Create(welcome, DataVersion::k2_1_1);
  while (!env.done()) {
    const std::string a = live->NextAction();
    const std::string fb = *env.Step(a).observation;
    live->Observe(a, fb);
    transcript.push_back({a, fb});
  }
  auto replay = Expert::Create(welcome, DataVersion::k2_1_1);
  for (const auto& [a, fb] : transcript) {
    EXPECT_EQ(replay->NextAction(), a);
    replay->Observe(a, fb);
  }
}

}  // namespace
}  // namespace viper::env
