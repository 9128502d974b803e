// The household environment: ALFWorld's command grammar, feedback text, admissible commands and
// goal checks over a generated game. Text only; `Renderer` turns the state into a frame.
#pragma once

#include "absl/strings/string_view.h"
#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

#include "env/env_options.h"
#include "env/game.h"

namespace viper::env {

enum class Verb : uint8_t {
  kGoTo, kOpen, kClose, kTake, kPut, kHeat, kCool, kClean, kUse,
  kExamineReceptacle, kExamineObject, kInventory, kLook,
};

struct Action {
  Verb verb = Verb::kLook;
  int16_t object = -1;      // index into Game::objects
  int16_t receptacle = -1;  // index into FloorPlan::receptacles
  int16_t lamp = -1;        // index into FloorPlan::lamps
};

struct StepResult {
  const std::string* observation = nullptr;  // valid until the next Reset/Step
  double reward = 0;
  bool done = false;
  bool won = false;
  bool admissible = false;  // false: "Nothing happens." and no state change
};

struct ObjectState {
  int location = -1;  // receptacle index, or kHeld
  bool hot = false, cold = false, clean = false;
};
inline constexpr int kHeld = -2;
inline constexpr int kMiddleOfRoom = -1;

class HouseholdEnv {
 public:
  explicit HouseholdEnv(EnvOptions options = {});

  const EnvOptions& options() const { return options_; }

  // Starts an episode; returns the welcome text (with the goal).
  const std::string& Reset(const Game& game);
  // Executes a command. Anything not admissible gets "Nothing happens." and changes nothing
  // (it still uses up a step). Leading/trailing blanks and letter case are ignored.
  StepResult Step(absl::string_view command);
  // Admissible commands in the current state, sorted as ALFWorld sorts them.
  const std::vector<std::string>& AdmissibleCommands();

  // Puts this env in the state of a game another engine plays (a real ALFWorld game), for the
  // renderer and DescribeView only: `location` is a receptacle index or kMiddleOfRoom, `held`
  // an object index or -1. Ends the episode (Step answers "Nothing happens.").
  void ShowState(const Game& game, int location, int held, std::vector<ObjectState> objects,
                 std::vector<bool> open, std::vector<bool> lamp_on);

  // State, for the renderer, the service and tests.
  const Game& game() const { return game_; }
  const FloorPlan& plan() const { return *game_.plan; }
  int location() const { return location_; }
  int held() const { return held_; }
  bool is_open(int receptacle) const { return open_[receptacle]; }
  bool lamp_on(int lamp) const { return lamp_on_[lamp]; }
  const ObjectState& object_state(int obj) const { return objects_[obj]; }
  // Objects lying in/on a receptacle, in listing order (closed receptacles included).
  std::vector<int> ObjectsIn(int receptacle) const;
  // Objects visible where the agent stands (none in the middle or at a closed receptacle).
  std::vector<int> VisibleObjects() const;
  std::vector<int> LampsAt(int receptacle) const;
  int steps() const { return steps_; }
  bool done() const { return done_; }
  bool won() const { return won_; }
  const std::string& observation() const { return observation_; }
  const std::string& goal() const { return game_.task.goal; }

 private:
  bool Accessible(int receptacle) const;
  std::string ContentsText(int receptacle) const;
  std::string RoomListingText() const;
  std::string Execute(const Action& a);
  std::string FormatCommand(const Action& a) const;
  void BuildAdmissible();
  bool CheckGoal() const;

  EnvOptions options_;
  Game game_;
  std::vector<ObjectState> objects_;
  std::vector<bool> open_;
  std::vector<bool> lamp_on_;
  int location_ = kMiddleOfRoom;
  int held_ = -1;
  int steps_ = 0;
  bool done_ = true;
  bool won_ = false;
  std::string observation_;
  bool admissible_valid_ = false;
  std::vector<std::string> admissible_;
  std::vector<Action> admissible_actions_;  // parallel to admissible_
};

}  // namespace viper::env
