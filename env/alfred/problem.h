// A real ALFWorld game (`game.tw-pddl`) read into plain tables: the entities of its PDDL problem
// with ALFWorld's demangled names, the initial facts, the goal formula and the grammar's task
// sentence. The domain and grammar are checked to be ALFWorld's own (alfred.pddl, 2.1.1 text);
// anything else is refused with a message naming what differs, rather than played wrongly.
#pragma once

#include <array>
#include <cstdint>
#include <string>
#include <utility>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

namespace viper::env::alfred {

enum class Kind : uint8_t { kAgent, kLocation, kReceptacle, kObject, kRType, kOType };
inline constexpr int kNumKinds = 6;

// The ALFRED domain's predicates that states, goals or texts read.
enum class Pred : uint8_t {
  kAtLocation,
  kReceptacleAtLocation,
  kObjectAtLocation,
  kOpenable,
  kOpened,
  kInReceptacle,
  kIsReceptacleObject,
  kInReceptacleObject,
  kReceptacleType,
  kCanContain,
  kObjectType,
  kHolds,
  kHoldsAny,
  kIsClean,
  kCleanable,
  kIsHot,
  kHeatable,
  kIsCool,
  kCoolable,
  kPickupable,
  kMoveable,
  kToggleable,
  kIsOn,
  kIsToggled,
  kSliceable,
  kIsSliced,
  kEquals,
};

// A goal formula: and/or/not/exists/forall over atoms whose terms are variables or entities.
struct Term {
  bool is_variable = false;
  int index = -1;  // variable slot, or entity index within its kind
  Kind kind = Kind::kObject;
};

struct Formula {
  enum class Op : uint8_t { kAnd, kOr, kNot, kExists, kForall, kAtom };
  Op op = Op::kAnd;
  std::vector<Formula> children;
  std::vector<std::pair<int, Kind>> variables;  // kExists / kForall: (slot, kind)
  Pred pred = Pred::kEquals;                    // kAtom
  std::vector<Term> terms;                      // kAtom
  // kExists / kForall over an `and`: for each conjunct, the variable (position in `variables`)
  // after whose binding it can be checked (-1: before any; variables.size(): after all), so a
  // search prunes early. Filled by PlanQuantifiers.
  std::vector<int> conjunct_levels;
};

// Fills conjunct_levels throughout `f`.
void PlanQuantifiers(Formula& f);

struct Entity {
  std::string id;    // lowercased PDDL name, e.g. "drawer_bar__plus_01_dot_58_bar_..."
  std::string name;  // ALFWorld's demangled name, e.g. "drawer 3"
};

// 2.1.1: the files as ALFWorld ships them (the paper's); 2.1.2+: as its patch script makes them
// ("You arrive at <receptacle>.", "move O to R", a help command).
enum class GrammarVersion { k2_1_1, k2_1_2 };
absl::string_view GrammarVersionName(GrammarVersion v);  // "2.1.1", "2.1.2+"

struct Problem {
  // Entities of each kind, sorted by id (the order TextWorld lists facts in).
  std::array<std::vector<Entity>, kNumKinds> entities;
  const std::vector<Entity>& of(Kind k) const { return entities[static_cast<int>(k)]; }
  int count(Kind k) const { return static_cast<int>(of(k).size()); }

  // Initial facts: (predicate, entity indices in argument order).
  std::vector<std::pair<Pred, std::vector<int>>> init;
  Formula goal;
  int goal_variables = 0;  // variable slots the goal uses
  std::string task;        // "Your task is to: put a clean mug in coffeemachine."
  GrammarVersion grammar = GrammarVersion::k2_1_1;  // the file's
};

// Reads and checks a game.tw-pddl file. `path` names it in every error.
absl::StatusOr<Problem> LoadTwPddl(const std::string& path);
// The same from the file's JSON text.
absl::StatusOr<Problem> ParseTwPddl(absl::string_view json_text, absl::string_view source);

// A PDDL problem of the alfred domain on its own, for games made in-process (env/generated):
// `task` is the sentence the grammar's task rule would hold. `source` names it in errors.
absl::StatusOr<Problem> ParsePddlProblem(const std::string& problem_text, std::string task,
                                         GrammarVersion grammar, absl::string_view source);

// ALFWorld's Demangler: the name is the id's text before the first "_bar_" (+ "basin" when the id
// contains it); instances of a name are numbered n..1 in ascending id order. Ids without "_bar_"
// keep their whole text and a trailing space.
std::vector<std::string> DemangleNames(const std::vector<std::string>& sorted_ids);

}  // namespace viper::env::alfred
