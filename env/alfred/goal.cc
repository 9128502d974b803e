// The goal check: the problem's :goal formula evaluated over the current state, as fast-downward
// checks it (existential variables range over every entity of their type).
#include <algorithm>

#include "env/alfred/alfred_game.h"

namespace viper::env::alfred {
namespace {

class GoalEvaluator {
 public:
  GoalEvaluator(const AlfredGame& game, std::vector<int>* binding)
      : g_(game), s_(game.state()), binding_(*binding) {}

  bool Eval(const Formula& f) {
    switch (f.op) {
      case Formula::Op::kAnd:
        for (const Formula& c : f.children) {
          if (!Eval(c)) return false;
        }
        return true;
      case Formula::Op::kOr:
        for (const Formula& c : f.children) {
          if (Eval(c)) return true;
        }
        return false;
      case Formula::Op::kNot:
        return !Eval(f.children[0]);
      case Formula::Op::kExists:
      case Formula::Op::kForall:
        return Quantify(f, 0);
      case Formula::Op::kAtom:
        return Atom(f);
    }
    return false;
  }

 private:
  // Whether the conjuncts planned at `level` hold under the current binding.
  bool LevelHolds(const Formula& f, int level) {
    const Formula& body = f.children[0];
    for (size_t c = 0; c < f.conjunct_levels.size(); ++c) {
      if (f.conjunct_levels[c] == level && !Eval(body.children[c])) return false;
    }
    return true;
  }

  bool Quantify(const Formula& f, size_t v) {
    const bool exists = f.op == Formula::Op::kExists;
    const bool planned = !f.conjunct_levels.empty();
    const int level = static_cast<int>(v);
    if (v == f.variables.size()) return planned ? LevelHolds(f, level) : Eval(f.children[0]);
    if (v == 0 && planned && !LevelHolds(f, -1)) {
      // The body is false whatever the binding: exists fails; forall fails unless vacuous.
      if (exists) return false;
      for (const auto& [slot, kind] : f.variables) {
        if (g_.problem().count(kind) == 0) return true;
      }
      return false;
    }
    const auto [slot, kind] = f.variables[v];
    const int n = g_.problem().count(kind);
    for (int i = 0; i < n; ++i) {
      binding_[slot] = i;
      const bool holds = (!planned || LevelHolds(f, level)) && Quantify(f, v + 1);
      if (holds == exists) return exists;
    }
    return !exists;
  }

  int Value(const Term& t) const { return t.is_variable ? binding_[t.index] : t.index; }

  bool Atom(const Formula& f) const {
    const int a = Value(f.terms[0]);
    const int b = f.terms.size() > 1 ? Value(f.terms[1]) : -1;
    const int objects = g_.problem().count(Kind::kObject);
    const int locations = g_.problem().count(Kind::kLocation);
    switch (f.pred) {
      case Pred::kEquals:
        return f.terms[0].kind == f.terms[1].kind && a == b;
      case Pred::kAtLocation:
        return s_.agent_location == b;
      case Pred::kReceptacleAtLocation:
        return g_.receptacle_location(a) == b;
      case Pred::kObjectAtLocation:
        return s_.object_at_location[a * locations + b];
      case Pred::kOpenable:
        return g_.openable(a);
      case Pred::kOpened:
        return s_.opened[a];
      case Pred::kInReceptacle:
        return g_.in_receptacle(a, b);
      case Pred::kReceptacleType:
        return g_.receptacle_type(a) == b;
      case Pred::kObjectType:
        return g_.object_type(a) == b;
      case Pred::kHolds:
        return s_.held[b];
      case Pred::kHoldsAny:
        return s_.holds_any;
      case Pred::kIsClean:
        return s_.clean[a];
      case Pred::kIsHot:
        return s_.hot[a];
      case Pred::kIsCool:
        return s_.cool[a];
      case Pred::kIsSliced:
        return s_.sliced[a];
      case Pred::kIsToggled:
        return s_.toggled[a];
      case Pred::kIsOn:
        return s_.on[a];
      default:
        break;
    }
    (void)objects;
    return g_.StaticFact(f.pred, a, b);
  }

  const AlfredGame& g_;
  const AlfredState& s_;
  std::vector<int>& binding_;
};

}  // namespace

void PlanQuantifiers(Formula& f) {
  for (Formula& c : f.children) PlanQuantifiers(c);
  if ((f.op != Formula::Op::kExists && f.op != Formula::Op::kForall) || f.children.empty() ||
      f.children[0].op != Formula::Op::kAnd) {
    return;
  }
  f.conjunct_levels.clear();
  for (const Formula& conjunct : f.children[0].children) {
    int level = -1;
    if (conjunct.op != Formula::Op::kAtom) {
      level = static_cast<int>(f.variables.size());
    } else {
      for (const Term& t : conjunct.terms) {
        if (!t.is_variable) continue;
        for (size_t v = 0; v < f.variables.size(); ++v) {
          if (f.variables[v].first == t.index) level = std::max(level, static_cast<int>(v));
        }
      }
    }
    f.conjunct_levels.push_back(level);
  }
}

bool AlfredGame::CheckGoal() { return GoalEvaluator(*this, &goal_binding_).Eval(problem_.goal); }

}  // namespace viper::env::alfred
