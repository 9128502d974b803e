// Plays a real ALFWorld game (a Problem read from game.tw-pddl) the way ALFWorld's text engine
// does: alfred.pddl's actions with their preconditions and effects, the 2.1.1 grammar's feedback
// texts, TextWorld's admissible commands (every applicable grounded action's command, sorted and
// deduplicated) and fast-downward's goal check. Lists follow TextWorld's order (facts sorted by
// entity id). Plain tables and no allocation-heavy search, so a step costs microseconds.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "absl/strings/string_view.h"
#include "env/alfred/problem.h"

namespace viper::env::alfred {

enum class ActionKind : uint8_t {
  kHelp,
  kLook,
  kInventory,
  kExamineReceptacle,
  kExamineObject,
  kGoto,
  kOpen,
  kClose,
  kPickup,
  kPut,
  kClean,
  kHeat,
  kCool,
  kToggle,
  kSlice,
};

struct GroundAction {
  ActionKind kind = ActionKind::kLook;
  int16_t object = -1;      // o / co
  int16_t receptacle = -1;  // r
  int16_t location = -1;    // lEnd of a goto
  int16_t tool = -1;        // ko of a slice
};

// The dynamic part of a game's state.
struct AlfredState {
  int agent_location = -1;
  std::vector<uint8_t> opened;         // [receptacle]
  std::vector<uint8_t> in_receptacle;  // [object * receptacles + receptacle]
  // TextWorld's state gains `not_inreceptacle(o, r)` when an action deletes inreceptacle(o, r)
  // (and loses it when one adds it back); the look text reads it.
  std::vector<uint8_t> not_in_receptacle;   // [object * receptacles + receptacle]
  std::vector<uint8_t> object_at_location;  // [object * locations + location]
  std::vector<uint8_t> held;                // [object]
  bool holds_any = false;
  std::vector<uint8_t> clean, hot, cool, sliced, toggled, on;  // [object]
};

class AlfredGame {
 public:
  // Plays the file's grammar version, or 2.1.2+ for a 2.1.1 file (as ALFWorld's patch script
  // would make it); a 2.1.2+ file is always played as 2.1.2+.
  explicit AlfredGame(Problem problem);
  AlfredGame(Problem problem, GrammarVersion play_as);
  GrammarVersion version() const { return version_; }

  const Problem& problem() const { return problem_; }
  const std::string& task() const { return problem_.task; }

  // Starts the episode; returns the intro text.
  const std::string& Reset();
  // Executes a command (stripped of blanks first). A command that is not admissible gets
  // "Nothing happens." and changes nothing.
  const std::string& Step(absl::string_view command);
  // Sorted, distinct, as TextWorld lists them.
  const std::vector<std::string>& AdmissibleCommands();
  bool won() const { return won_; }
  // The receptacle the agent went to last (-1: the middle of the room), for drawing its view.
  int facing_receptacle() const { return facing_; }
  bool last_command_admissible() const { return last_admissible_; }

  const AlfredState& state() const { return state_; }
  // Static facts, for the renderer and tests.
  const std::vector<int>& receptacles_at(int location) const { return receptacles_at_[location]; }
  int receptacle_location(int receptacle) const { return receptacle_location_[receptacle]; }
  bool openable(int receptacle) const { return openable_[receptacle]; }
  int object_type(int object) const { return object_type_[object]; }
  int receptacle_type(int receptacle) const { return receptacle_type_[receptacle]; }
  bool in_receptacle(int o, int r) const { return state_.in_receptacle[o * NumReceptacles() + r]; }
  // A predicate of the initial facts that no action changes (pickupable, cleanable, canContain,
  // ...), for goal formulas; false for dynamic predicates.
  bool StaticFact(Pred pred, int a, int b) const;

 private:
  int NumObjects() const { return problem_.count(Kind::kObject); }
  int NumReceptacles() const { return problem_.count(Kind::kReceptacle); }
  int NumLocations() const { return problem_.count(Kind::kLocation); }
  const std::string& Name(Kind k, int i) const { return problem_.of(k)[i].name; }
  bool AtLocation(int o, int l) const { return state_.object_at_location[o * NumLocations() + l]; }
  bool Reachable(int r) const;  // r at the agent's location and open or not openable

  void LoadStatics();
  void ApplyInit();
  void PrepareGotos();
  void NoteGoalPredicates(const Formula& f);
  void BuildAdmissible();
  void AddAction(const GroundAction& a, std::string command);
  std::string Execute(const GroundAction& a);
  bool CheckGoal();

  // Texts of the 2.1.1 grammar.
  std::string LookText() const;
  std::string ReceptacleText(int r) const;  // examineReceptacle.feedback
  std::string ObjectText(int o) const;      // examineObject.feedback
  std::string InventoryText() const;

  Problem problem_;
  // Static facts.
  std::vector<int> receptacle_location_;          // [receptacle], -1 when nowhere
  std::vector<std::vector<int>> receptacles_at_;  // [location] -> receptacles, id order
  std::vector<uint8_t> openable_;                 // [receptacle]
  std::vector<int> receptacle_type_;              // [receptacle] -> rtype, -1 when untyped
  std::vector<int> object_type_;                  // [object] -> otype
  std::vector<uint8_t> can_contain_;              // [rtype * otypes + otype]
  std::vector<uint8_t> pickupable_, cleanable_, heatable_, coolable_, toggleable_, sliceable_,
      receptacle_object_;                      // [object]
  std::vector<uint8_t> in_receptacle_object_;  // [inner * objects + outer]
  std::vector<uint8_t> clean_type_, heat_type_,
      cool_type_;                    // [rtype]: sink(basin), microwave, fridge
  std::vector<uint8_t> knife_type_;  // [otype]: knife, butterknife

  AlfredState initial_state_;
  std::string intro_;
  // Every "go to R" in command order; the ones at the agent's location are left out per step.
  std::vector<std::pair<std::string, GroundAction>> gotos_;
  uint64_t goal_predicates_ = 0;  // bit per Pred the goal reads: re-check only when one changes

  AlfredState state_;
  bool won_ = false;
  int facing_ = -1;
  GrammarVersion version_ = GrammarVersion::k2_1_1;
  bool last_admissible_ = false;
  std::string observation_;
  bool admissible_valid_ = false;
  std::vector<std::string> admissible_;
  std::vector<GroundAction> admissible_actions_;  // parallel to admissible_
  std::vector<std::pair<std::string, GroundAction>> scratch_;
  std::vector<int> goal_binding_;
};

// "a x", "a x, and a y", "a x, a y, and a z"; "nothing" when empty.
std::string DisplayList(const std::vector<std::string>& items);

}  // namespace viper::env::alfred
