#include "env/household_env.h"

#include <algorithm>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "env/expert.h"
#include "gtest/gtest.h"

namespace viper::env {
namespace {

// Finds a game of the given task type whose floor plan has an openable receptacle.
Game FindGame(TaskType type, Split split = Split::kTrain) {
  auto set = GameSet::Create(split, kDefaultGenerationSeed);
  for (int i = 0; i < set->size(); ++i) {
    if (set->task_of(i) == type) return *set->Generate(i);
  }
  ADD_FAILURE() << "no game of that type";
  return {};
}

bool Contains(const std::vector<std::string>& v, const std::string& s) {
  return std::find(v.begin(), v.end(), s) != v.end();
}

int FindReceptacleOfType(const FloorPlan& plan, const char* type) {
  const int t = Catalog::Get().FindReceptacle(type);
  for (size_t i = 0; i < plan.receptacles.size(); ++i) {
    if (plan.receptacles[i].type == t) return static_cast<int>(i);
  }
  return -1;
}

TEST(HouseholdEnvTest, WelcomeTextIsAlfworlds) {
  HouseholdEnv env;
  const Game game = FindGame(TaskType::kHeat);
  const std::string& welcome = env.Reset(game);
  EXPECT_TRUE(absl::StartsWith(welcome,
                               "-= Welcome to TextWorld, ALFRED! =-\n\nYou are in the middle of a room. "
                               "Looking quickly around you, you see a "));
  EXPECT_TRUE(absl::EndsWith(welcome, absl::StrCat("\n\nYour task is to: ", game.task.goal, ".")));
  EXPECT_NE(welcome.find(", and a "), std::string::npos);
  EXPECT_EQ(env.steps(), 0);
  EXPECT_FALSE(env.done());
}

TEST(HouseholdEnvTest, GrammarAndFeedbackText) {
  HouseholdEnv env;
  const Game game = FindGame(TaskType::kCool);  // kitchens: fridge, microwave, sink
  env.Reset(game);
  const int fridge = FindReceptacleOfType(*game.plan, "Fridge");
  ASSERT_GE(fridge, 0);
  const std::string fridge_name = game.plan->receptacles[fridge].name;
  ASSERT_TRUE(Contains(env.AdmissibleCommands(), "go to " + fridge_name));
  EXPECT_FALSE(Contains(env.AdmissibleCommands(), "open " + fridge_name)) << "not there yet";
  auto r = env.Step("go to " + fridge_name);
  EXPECT_TRUE(r.admissible);
  EXPECT_EQ(*r.observation, absl::StrCat("You arrive at ", fridge_name, ". The ", fridge_name, " is closed."));
  EXPECT_TRUE(Contains(env.AdmissibleCommands(), "open " + fridge_name));
  EXPECT_TRUE(Contains(env.AdmissibleCommands(), "examine " + fridge_name));
  EXPECT_FALSE(Contains(env.AdmissibleCommands(), "go to " + fridge_name));
  r = env.Step("open " + fridge_name);
  EXPECT_TRUE(absl::StartsWith(*r.observation, absl::StrCat("You open the ", fridge_name, ". The ", fridge_name,
                                                             " is open. In it, you see ")));
  EXPECT_TRUE(Contains(env.AdmissibleCommands(), "close " + fridge_name));
  r = env.Step("close " + fridge_name);
  EXPECT_EQ(*r.observation, absl::StrCat("You close the ", fridge_name, "."));
  EXPECT_EQ(*env.Step("inventory").observation, "You are not carrying anything.");
  EXPECT_EQ(*env.Step("look").observation,
            absl::StrCat("You are facing the ", fridge_name, ". Next to it, you see nothing."));
  EXPECT_EQ(env.steps(), 5);
}

TEST(HouseholdEnvTest, TakePutHeatExamine) {
  HouseholdEnv env;
  const Game game = FindGame(TaskType::kHeat);
  env.Reset(game);
  // Take an instance of the task object from wherever it is (opening if needed).
  int obj = -1;
  for (size_t i = 0; i < game.objects.size(); ++i) {
    if (game.objects[i].type == game.task.object_type) obj = static_cast<int>(i);
  }
  ASSERT_GE(obj, 0);
  const auto& o = game.objects[obj];
  const std::string at = game.plan->receptacles[o.receptacle].name;
  env.Step("go to " + at);
  if (!Contains(env.AdmissibleCommands(), "take " + o.name + " from " + at)) env.Step("open " + at);
  auto r = env.Step("take " + o.name + " from " + at);
  ASSERT_TRUE(r.admissible);
  EXPECT_EQ(*r.observation, absl::StrCat("You pick up the ", o.name, " from the ", at, "."));
  EXPECT_EQ(env.held(), obj);
  EXPECT_EQ(*env.Step("inventory").observation, absl::StrCat("You are carrying: a ", o.name, "."));
  EXPECT_EQ(*env.Step("examine " + o.name).observation, absl::StrCat("There's nothing special about ", o.name, "."));
  const int mw = FindReceptacleOfType(*game.plan, "Microwave");
  const std::string mw_name = game.plan->receptacles[mw].name;
  env.Step("go to " + mw_name);
  r = env.Step("heat " + o.name + " with " + mw_name);
  ASSERT_TRUE(r.admissible);
  EXPECT_EQ(*r.observation, absl::StrCat("You heat the ", o.name, " using the ", mw_name, "."));
  const std::string type = Catalog::Get().object(o.type).lower;
  EXPECT_EQ(*env.Step("examine " + o.name).observation, absl::StrCat("This is a hot ", type, "."));
  EXPECT_TRUE(env.object_state(obj).hot);
  EXPECT_FALSE(env.won());
}

TEST(HouseholdEnvTest, BadCommandsChangeNothing) {
  HouseholdEnv env;
  const Game game = FindGame(TaskType::kPickAndPlace);
  env.Reset(game);
  const auto before = env.AdmissibleCommands();
  for (const char* bad : {"", "fly to the moon", "take", "go to", "go to spaceship 1", "take apple 99 from fridge 1",
                          "put a in/on b", "open", "heat", "\x01\x02", "go to countertop 1 please"}) {
    auto r = env.Step(bad);
    EXPECT_FALSE(r.admissible) << bad;
    EXPECT_EQ(*r.observation, "Nothing happens.") << bad;
    EXPECT_EQ(env.location(), kMiddleOfRoom);
    EXPECT_EQ(env.held(), -1);
  }
  EXPECT_EQ(env.AdmissibleCommands(), before);
  EXPECT_EQ(env.steps(), 11) << "an invalid command still uses a step";
  // Case and surrounding blanks are forgiven, as ALFWorld's parser does.
  const std::string go = "  GO TO   " + game.plan->receptacles[0].name + " ";
  EXPECT_TRUE(env.Step(go).admissible);
}

TEST(HouseholdEnvTest, EpisodeCapEndsEpisode) {
  EnvOptions options;
  options.episode_cap = 3;
  HouseholdEnv env(options);
  env.Reset(FindGame(TaskType::kPickTwo));
  EXPECT_FALSE(env.Step("look").done);
  EXPECT_FALSE(env.Step("look").done);
  auto r = env.Step("look");
  EXPECT_TRUE(r.done);
  EXPECT_FALSE(r.won);
  EXPECT_EQ(r.reward, 0);
  EXPECT_TRUE(env.AdmissibleCommands().empty());
  EXPECT_EQ(*env.Step("look").observation, "Nothing happens.");
  EXPECT_EQ(env.steps(), 3);
}

TEST(HouseholdEnvTest, AdmissibleCommandsAreSortedAndAllValid) {
  HouseholdEnv env;
  auto set = GameSet::Create(Split::kTrain, 3);
  for (int g = 0; g < 20; ++g) {
    env.Reset(*set->Generate(g));
    for (int s = 0; s < 15 && !env.done(); ++s) {
      const auto cmds = env.AdmissibleCommands();
      EXPECT_TRUE(std::is_sorted(cmds.begin(), cmds.end()));
      EXPECT_TRUE(Contains(cmds, "look"));
      EXPECT_TRUE(Contains(cmds, "inventory"));
      const auto& pick = cmds[(g * 7 + s * 3) % cmds.size()];
      EXPECT_TRUE(env.Step(pick).admissible) << pick;
    }
  }
}

TEST(HouseholdEnvTest, DataVersion213UsesMove) {
  EnvOptions options;
  options.data_version = DataVersion::k2_1_3;
  options.episode_cap = 50;  // room for the expert's search of a large scene
  HouseholdEnv env(options);
  const Game game = FindGame(TaskType::kPickAndPlace);
  env.Reset(game);
  auto expert = Expert::Create(env.observation(), options.data_version);
  ASSERT_TRUE(expert.ok());
  bool saw_move = false;
  while (!env.done()) {
    const std::string a = expert->NextAction();
    if (absl::StartsWith(a, "move ")) {
      saw_move = true;
      auto r = env.Step(a);
      EXPECT_TRUE(absl::StartsWith(*r.observation, "You move the "));
      expert->Observe(a, *r.observation);
      continue;
    }
    expert->Observe(a, *env.Step(a).observation);
    for (const auto& c : env.AdmissibleCommands()) EXPECT_FALSE(absl::StartsWith(c, "put ")) << c;
  }
  EXPECT_TRUE(saw_move);
  EXPECT_TRUE(env.won());
}

TEST(HouseholdEnvTest, WinGivesRewardOnce) {
  EnvOptions options;
  options.episode_cap = 50;  // room for the expert's search of a large scene
  HouseholdEnv env(options);
  const Game game = FindGame(TaskType::kPickAndPlace);
  env.Reset(game);
  auto expert = Expert::Create(env.observation(), DataVersion::k2_1_1);
  double total = 0;
  while (!env.done()) {
    const std::string a = expert->NextAction();
    auto r = env.Step(a);
    total += r.reward;
    expert->Observe(a, *r.observation);
  }
  EXPECT_TRUE(env.won());
  EXPECT_EQ(total, 1.0);
  EXPECT_EQ(env.Step("look").reward, 0.0);
}

TEST(HouseholdEnvTest, LookTaskNeedsObjectAndLitLamp) {
  HouseholdEnv env;
  const Game game = FindGame(TaskType::kLookInLight);
  env.Reset(game);
  // Switching on the lamp without holding the object does not win.
  const LampInstance* lamp = nullptr;
  for (const auto& l : game.plan->lamps) if (l.type == game.task.lamp) lamp = &l;
  ASSERT_NE(lamp, nullptr);
  env.Step("go to " + game.plan->receptacles[lamp->receptacle].name);
  auto r = env.Step("use " + lamp->name);
  ASSERT_TRUE(r.admissible);
  EXPECT_EQ(*r.observation, absl::StrCat("You turn on the ", lamp->name, "."));
  EXPECT_FALSE(r.won);
}

}  // namespace
}  // namespace viper::env
