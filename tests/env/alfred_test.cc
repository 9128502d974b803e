// Unit tests of the built-in engine's reading of game.tw-pddl files (the differential test
// alfworld_diff_test.sh checks the play itself against ALFWorld's engine on the real games).
#include <string>

#include "env/alfred/alfred_game.h"
#include "env/alfred/problem.h"
#include "env/alfred/sexpr.h"
#include "gtest/gtest.h"
#include "nlohmann/json.hpp"

namespace viper::env::alfred {
namespace {

TEST(AlfredNamesTest, DemanglesAsAlfworldDoes) {
  // Sorted ids; ALFWorld numbers each name n..1 in id order and appends "basin" for basins.
  const std::vector<std::string> ids = {"agent1", "cabinettype", "drawer_bar__minus_01", "drawer_bar__plus_02",
                                        "loc_bar_3", "sink_bar_00_bar_sinkbasin"};
  EXPECT_EQ(DemangleNames(ids), (std::vector<std::string>{"agent1 ", "cabinettype ", "drawer 2", "drawer 1",
                                                           "loc 1", "sinkbasin 1"}));
}

TEST(AlfredNamesTest, ListsLikeTextWorld) {
  EXPECT_EQ(DisplayList({}), "nothing");
  EXPECT_EQ(DisplayList({"a mug 1"}), "a mug 1");
  EXPECT_EQ(DisplayList({"a mug 1", "a cup 2"}), "a mug 1, and a cup 2");
  EXPECT_EQ(DisplayList({"a", "b", "c"}), "a, b, and c");
}

TEST(AlfredSexprTest, ParsesAndRefusesBadText) {
  absl::StatusOr<Sexpr> e = ParseSexpr("(define ; comment\n (Foo ?X - object))");
  ASSERT_TRUE(e.ok()) << e.status();
  EXPECT_EQ(e->Head(), "define");
  EXPECT_EQ(e->items[1].items[1].atom, "?x");  // lowercased as fast-downward reads it
  EXPECT_NE(ParseSexpr("(a (b)").status().message().find("missing ')'"), std::string::npos);
  EXPECT_NE(ParseSexpr("(a))").status().message().find("text after"), std::string::npos);
  EXPECT_NE(ParseSexpr(std::string(500, '(')).status().message().find("too deep"), std::string::npos);
}

// A minimal game in ALFWorld's file format: one cabinet with an apple, one fridge.
std::string MiniGame(const std::string& grammar_put = "put {o} in/on {r}", const std::string& extra_init = "") {
  const std::string domain =
      "(define (domain alfred) (:action look) (:action inventory) (:action examineReceptacle) "
      "(:action examineObject) (:action GotoLocation) (:action OpenObject) (:action CloseObject) "
      "(:action PickupObject) (:action PutObject) (:action CleanObject) (:action HeatObject) "
      "(:action CoolObject) (:action ToggleObject) (:action SliceObject))";
  const std::string grammar = std::string(R"(grammar :: """ {"task": [{"rhs": "Your task is to: cool some apple."}],)") +
      R"( "intro": [{"rhs": "-= Welcome to TextWorld, ALFRED! =-\n\n#look.feedback#\n\n#task#"}],)" +
      R"( "GotoLocation.feedback": [{"rhs": "You arrive at {lend.name}. #examineReceptacle.feedback#"}],)" +
      R"( "x": [{"rhs": "You are in the middle of a room. Looking quickly around you, you see #list_appliances#."}],)" +
      R"( "y": [{"rhs": "There's nothing special about {o.name}."}]} """;)" +
      "\naction PutObject {\n    template :: \"" + grammar_put + "\";\n}\n" +
      "action GotoLocation {\n    template :: \"go to [{r.name | receptacleatlocation(r:receptacle, lend:location)}]\";\n}\n";
  const std::string problem =
      "(define (problem p) (:domain alfred) (:objects agent1 - agent "
      "Apple_bar_1 - object Cabinet_bar_1 Fridge_bar_1 - receptacle loc_bar_1 loc_bar_2 loc_bar_3 - location "
      "AppleType - otype CabinetType FridgeType - rtype)"
      "(:init (atLocation agent1 loc_bar_3) (receptacleAtLocation Cabinet_bar_1 loc_bar_1) "
      "(receptacleAtLocation Fridge_bar_1 loc_bar_2) (openable Fridge_bar_1) "
      "(receptacleType Cabinet_bar_1 CabinetType) (receptacleType Fridge_bar_1 FridgeType) "
      "(objectType Apple_bar_1 AppleType) (pickupable Apple_bar_1) (coolable Apple_bar_1) "
      "(inReceptacle Apple_bar_1 Cabinet_bar_1) (objectAtLocation Apple_bar_1 loc_bar_1) "
      "(canContain FridgeType AppleType) (canContain CabinetType AppleType)" + extra_init + ")"
      "(:goal (exists (?o - object) (and (objectType ?o AppleType) (isCool ?o)))))";
  return nlohmann::json({{"pddl_domain", domain}, {"grammar", grammar}, {"pddl_problem", problem}, {"solvable", true}}).dump();
}

TEST(AlfredGameTest, PlaysTheDomainsActions) {
  absl::StatusOr<Problem> problem = ParseTwPddl(MiniGame(), "mini");
  ASSERT_TRUE(problem.ok()) << problem.status();
  AlfredGame game(*std::move(problem));
  EXPECT_EQ(game.Reset(),
            "-= Welcome to TextWorld, ALFRED! =-\n\nYou are in the middle of a room. Looking quickly around you, "
            "you see a cabinet 1, and a fridge 1.\n\nYour task is to: cool some apple.");
  EXPECT_EQ(game.AdmissibleCommands(), (std::vector<std::string>{"go to cabinet 1", "go to fridge 1", "inventory", "look"}));
  EXPECT_EQ(game.Step("  go to cabinet 1 "), "You arrive at loc 3. On the cabinet 1, you see a apple 1.");
  EXPECT_EQ(game.AdmissibleCommands(), (std::vector<std::string>{"examine cabinet 1", "go to fridge 1", "inventory",
                                                                 "look", "take apple 1 from cabinet 1"}));
  EXPECT_EQ(game.Step("examine apple 1"), "Nothing happens.");
  EXPECT_FALSE(game.last_command_admissible());
  EXPECT_EQ(game.Step("take apple 1 from cabinet 1"), "You pick up the apple 1 from the cabinet 1.");
  EXPECT_EQ(game.Step("examine apple 1"), "There's nothing special about apple 1.");
  EXPECT_EQ(game.Step("go to fridge 1"), "You arrive at loc 2. The fridge 1 is closed.");
  EXPECT_FALSE(game.won());
  EXPECT_EQ(game.Step("cool apple 1 with fridge 1"), "You cool the apple 1 using the fridge 1.");
  EXPECT_TRUE(game.won());
  EXPECT_EQ(game.Step("examine apple 1"), "This is a cold apple 1.");
  EXPECT_EQ(game.Step("open fridge 1"), "You open the fridge 1. The fridge 1 is open. In it, you see nothing.");
  EXPECT_EQ(game.Step("inventory"), "You are carrying: a apple 1.");
  // Reset restores the initial state.
  game.Reset();
  EXPECT_FALSE(game.won());
  EXPECT_EQ(game.Step("inventory"), "You are not carrying anything.");
}

TEST(AlfredProblemTest, RefusesWhatItCannotPlayAndNamesIt) {
  struct Case {
    std::string text;
    std::string needle;
  };
  const std::vector<Case> cases = {
      {"{not json", "mini: not valid JSON"},
      {R"({"grammar": "", "pddl_problem": ""})", "lacks the string 'pddl_domain'"},
      {MiniGame("move {o} to {r}"), "neither ALFWorld's 2.1.1 grammar"},
      {MiniGame("put {o} in/on {r}", " (flying Apple_bar_1)"), "unknown predicate 'flying'"},
      {MiniGame("put {o} in/on {r}", " (inReceptacle Cabinet_bar_1 Apple_bar_1)"), "wrong type"},
      {MiniGame("put {o} in/on {r}", " (openable Ghost_bar_1)"), "unknown object 'ghost_bar_1'"},
  };
  for (const Case& c : cases) {
    absl::StatusOr<Problem> p = ParseTwPddl(c.text, "mini");
    ASSERT_FALSE(p.ok()) << c.needle;
    EXPECT_NE(p.status().message().find(c.needle), std::string::npos) << p.status();
  }
  EXPECT_EQ(LoadTwPddl("/no/such/game.tw-pddl").status().code(), absl::StatusCode::kNotFound);
}

}  // namespace
}  // namespace viper::env::alfred
