#include "env/alfred/problem.h"

#include <algorithm>
#include <fstream>
#include <sstream>

#include "absl/container/flat_hash_map.h"
#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_replace.h"
#include "absl/types/span.h"
#include "env/alfred/sexpr.h"
#include "nlohmann/json.hpp"

namespace viper::env::alfred {
namespace {

struct PredInfo {
  const char* name;
  Pred pred;
  std::vector<Kind> args;
};

const std::vector<PredInfo>& Predicates() {
  using K = Kind;
  static const std::vector<PredInfo> kPreds = {
      {"atlocation", Pred::kAtLocation, {K::kAgent, K::kLocation}},
      {"receptacleatlocation", Pred::kReceptacleAtLocation, {K::kReceptacle, K::kLocation}},
      {"objectatlocation", Pred::kObjectAtLocation, {K::kObject, K::kLocation}},
      {"openable", Pred::kOpenable, {K::kReceptacle}},
      {"opened", Pred::kOpened, {K::kReceptacle}},
      {"inreceptacle", Pred::kInReceptacle, {K::kObject, K::kReceptacle}},
      {"isreceptacleobject", Pred::kIsReceptacleObject, {K::kObject}},
      {"inreceptacleobject", Pred::kInReceptacleObject, {K::kObject, K::kObject}},
      {"receptacletype", Pred::kReceptacleType, {K::kReceptacle, K::kRType}},
      {"cancontain", Pred::kCanContain, {K::kRType, K::kOType}},
      {"objecttype", Pred::kObjectType, {K::kObject, K::kOType}},
      {"holds", Pred::kHolds, {K::kAgent, K::kObject}},
      {"holdsany", Pred::kHoldsAny, {K::kAgent}},
      {"isclean", Pred::kIsClean, {K::kObject}},
      {"cleanable", Pred::kCleanable, {K::kObject}},
      {"ishot", Pred::kIsHot, {K::kObject}},
      {"heatable", Pred::kHeatable, {K::kObject}},
      {"iscool", Pred::kIsCool, {K::kObject}},
      {"coolable", Pred::kCoolable, {K::kObject}},
      {"pickupable", Pred::kPickupable, {K::kObject}},
      {"moveable", Pred::kMoveable, {K::kObject}},
      {"toggleable", Pred::kToggleable, {K::kObject}},
      {"ison", Pred::kIsOn, {K::kObject}},
      {"istoggled", Pred::kIsToggled, {K::kObject}},
      {"sliceable", Pred::kSliceable, {K::kObject}},
      {"issliced", Pred::kIsSliced, {K::kObject}},
  };
  return kPreds;
}

const PredInfo* FindPredicate(absl::string_view name) {
  for (const PredInfo& p : Predicates()) {
    if (name == p.name) return &p;
  }
  return nullptr;
}

absl::StatusOr<Kind> ParseKind(absl::string_view type) {
  if (type == "agent") return Kind::kAgent;
  if (type == "location") return Kind::kLocation;
  if (type == "receptacle") return Kind::kReceptacle;
  if (type == "object") return Kind::kObject;
  if (type == "rtype") return Kind::kRType;
  if (type == "otype") return Kind::kOType;
  return absl::InvalidArgumentError(absl::StrCat("unknown PDDL type '", type, "'"));
}

// `name - type` lists, as :objects and quantifiers write them.
absl::StatusOr<std::vector<std::pair<std::string, Kind>>> ParseTypedList(
    const std::vector<Sexpr>& items, size_t begin) {
  std::vector<std::pair<std::string, Kind>> out;
  std::vector<std::string> pending;
  for (size_t i = begin; i < items.size(); ++i) {
    if (items[i].is_list) return absl::InvalidArgumentError("a list inside a typed name list");
    if (items[i].atom == "-") {
      if (i + 1 >= items.size() || items[i + 1].is_list) {
        return absl::InvalidArgumentError("'-' without a type");
      }
      absl::StatusOr<Kind> kind = ParseKind(items[i + 1].atom);
      if (!kind.ok()) return kind.status();
      for (std::string& n : pending) out.emplace_back(std::move(n), *kind);
      pending.clear();
      ++i;
    } else {
      pending.push_back(items[i].atom);
    }
  }
  if (!pending.empty()) {
    return absl::InvalidArgumentError(absl::StrCat("'", pending[0], "' has no type"));
  }
  return out;
}

class ProblemBuilder {
 public:
  absl::Status AddObjects(const Sexpr& section) {
    absl::StatusOr<std::vector<std::pair<std::string, Kind>>> typed =
        ParseTypedList(section.items, 1);
    if (!typed.ok()) return typed.status();
    for (auto& [id, kind] : *typed) {
      if (!kind_of_.emplace(id, kind).second) {
        return absl::InvalidArgumentError(absl::StrCat("object '", id, "' is declared twice"));
      }
      problem_.entities[static_cast<int>(kind)].push_back({id, ""});
    }
    return absl::OkStatus();
  }

  // Sorts each kind by id, names every entity and indexes them.
  absl::Status Index() {
    std::vector<std::string> all;
    for (auto& list : problem_.entities) {
      std::sort(list.begin(), list.end(),
                [](const Entity& a, const Entity& b) { return a.id < b.id; });
      for (int i = 0; i < static_cast<int>(list.size()); ++i) index_of_[list[i].id] = i;
      for (const Entity& e : list) all.push_back(e.id);
    }
    if (problem_.count(Kind::kAgent) != 1) {
      return absl::InvalidArgumentError(
          absl::StrCat("the problem has ", problem_.count(Kind::kAgent), " agents (expected 1)"));
    }
    std::sort(all.begin(), all.end());
    const std::vector<std::string> names = DemangleNames(all);
    absl::flat_hash_map<std::string, std::string> name_of;
    for (size_t i = 0; i < all.size(); ++i) name_of[all[i]] = names[i];
    for (auto& list : problem_.entities) {
      for (Entity& e : list) e.name = name_of[e.id];
    }
    return absl::OkStatus();
  }

  absl::StatusOr<int> EntityIndex(const std::string& id, Kind want) const {
    const auto k = kind_of_.find(id);
    if (k == kind_of_.end())
      return absl::InvalidArgumentError(absl::StrCat("unknown object '", id, "'"));
    if (k->second != want) {
      return absl::InvalidArgumentError(absl::StrCat("'", id, "' has the wrong type here"));
    }
    return index_of_.at(id);
  }

  absl::Status AddInit(const Sexpr& section) {
    for (size_t i = 1; i < section.items.size(); ++i) {
      const Sexpr& fact = section.items[i];
      if (!fact.is_list || fact.items.empty())
        return absl::InvalidArgumentError("an init fact is not a list");
      const PredInfo* info = FindPredicate(fact.Head());
      if (info == nullptr) {
        return absl::InvalidArgumentError(
            absl::StrCat("init uses unknown predicate '", fact.Head(), "'"));
      }
      if (fact.items.size() != info->args.size() + 1) {
        return absl::InvalidArgumentError(
            absl::StrCat("init fact ", info->name, " has ", fact.items.size() - 1, " arguments"));
      }
      std::vector<int> args;
      for (size_t a = 0; a < info->args.size(); ++a) {
        if (fact.items[a + 1].is_list)
          return absl::InvalidArgumentError("an init argument is a list");
        absl::StatusOr<int> idx = EntityIndex(fact.items[a + 1].atom, info->args[a]);
        if (!idx.ok())
          return absl::InvalidArgumentError(
              absl::StrCat("init ", info->name, ": ", idx.status().message()));
        args.push_back(*idx);
      }
      problem_.init.emplace_back(info->pred, std::move(args));
    }
    return absl::OkStatus();
  }

  absl::StatusOr<Formula> ParseFormula(
      const Sexpr& e, absl::flat_hash_map<std::string, std::pair<int, Kind>> scope) {
    if (!e.is_list || e.items.empty())
      return absl::InvalidArgumentError("a goal formula is not a list");
    const std::string& head = e.Head();
    Formula f;
    if (head == "and" || head == "or" || head == "not") {
      f.op = head == "and"  ? Formula::Op::kAnd
             : head == "or" ? Formula::Op::kOr
                            : Formula::Op::kNot;
      if (f.op == Formula::Op::kNot && e.items.size() != 2)
        return absl::InvalidArgumentError("'not' takes one formula");
      for (size_t i = 1; i < e.items.size(); ++i) {
        absl::StatusOr<Formula> child = ParseFormula(e.items[i], scope);
        if (!child.ok()) return child.status();
        f.children.push_back(*std::move(child));
      }
      return f;
    }
    if (head == "exists" || head == "forall") {
      if (e.items.size() != 3 || !e.items[1].is_list) {
        return absl::InvalidArgumentError(
            absl::StrCat("'", head, "' takes (variables) and one formula"));
      }
      f.op = head == "exists" ? Formula::Op::kExists : Formula::Op::kForall;
      absl::StatusOr<std::vector<std::pair<std::string, Kind>>> vars =
          ParseTypedList(e.items[1].items, 0);
      if (!vars.ok()) return vars.status();
      for (auto& [name, kind] : *vars) {
        const int slot = problem_.goal_variables++;
        scope[name] = {slot, kind};
        f.variables.emplace_back(slot, kind);
      }
      absl::StatusOr<Formula> body = ParseFormula(e.items[2], scope);
      if (!body.ok()) return body.status();
      f.children.push_back(*std::move(body));
      return f;
    }
    f.op = Formula::Op::kAtom;
    const PredInfo* info = FindPredicate(head);
    if (head == "=") {
      f.pred = Pred::kEquals;
    } else if (info == nullptr) {
      return absl::InvalidArgumentError(
          absl::StrCat("the goal uses unknown predicate '", head, "'"));
    } else {
      f.pred = info->pred;
    }
    const size_t arity = info ? info->args.size() : 2;
    if (e.items.size() != arity + 1)
      return absl::InvalidArgumentError(absl::StrCat("goal atom ", head, " has the wrong arity"));
    for (size_t a = 1; a < e.items.size(); ++a) {
      const Sexpr& t = e.items[a];
      if (t.is_list) return absl::InvalidArgumentError("a goal argument is a list");
      Term term;
      if (!t.atom.empty() && t.atom[0] == '?') {
        const auto v = scope.find(t.atom);
        if (v == scope.end())
          return absl::InvalidArgumentError(absl::StrCat("goal variable ", t.atom, " is unbound"));
        term.is_variable = true;
        term.index = v->second.first;
        term.kind = v->second.second;
      } else {
        const auto k = kind_of_.find(t.atom);
        if (k == kind_of_.end())
          return absl::InvalidArgumentError(
              absl::StrCat("the goal names unknown object '", t.atom, "'"));
        term.kind = k->second;
        term.index = index_of_.at(t.atom);
      }
      if (info != nullptr && term.kind != info->args[a - 1]) {
        return absl::InvalidArgumentError(
            absl::StrCat("goal atom ", head, ": argument ", a, " has the wrong type"));
      }
      f.terms.push_back(term);
    }
    return f;
  }

  Problem& problem() { return problem_; }

 private:
  Problem problem_;
  absl::flat_hash_map<std::string, Kind> kind_of_;
  absl::flat_hash_map<std::string, int> index_of_;
};

// The grammar rules that the engine's texts reproduce; a file whose grammar lacks one is not a
// grammar this engine plays. The common ones, then 2.1.1's and 2.1.2+'s (ALFWorld's
// scripts/patch_tw-pddl.py: arrival names the receptacle, "move O to R", a help action).
constexpr const char* kGrammar211Only[] = {
    R"("rhs": "You arrive at {lend.name}. #examineReceptacle.feedback#")",
    R"(template :: "put {o} in/on {r}";)",
};
constexpr const char* kGrammar212Only[] = {
    R"("rhs": "You arrive at {r.name}. #examineReceptacle.feedback#")",
    R"(template :: "move {o} to {r}";)",
    R"(You move the {o.name} to the {r.name}.)",
    "action help {",
};
constexpr const char* kGrammarCommon[] = {
    R"("rhs": "-= Welcome to TextWorld, ALFRED! =-\n\n#look.feedback#\n\n#task#")",
    R"(template :: "go to [{r.name | receptacleatlocation(r:receptacle, lend:location)}]";)",
    R"("rhs": "You are in the middle of a room. Looking quickly around you, you see #list_appliances#.")",
    R"("rhs": "There's nothing special about {o.name}.")",
};

absl::StatusOr<std::string> TaskSentence(const std::string& grammar) {
  const size_t open = grammar.find("\"\"\"");
  const size_t close = open == std::string::npos ? open : grammar.find("\"\"\"", open + 3);
  if (close == std::string::npos)
    return absl::InvalidArgumentError("grammar has no \"\"\"-quoted rule block");
  nlohmann::json rules =
      nlohmann::json::parse(grammar.substr(open + 3, close - open - 3), nullptr, false);
  if (rules.is_discarded() || !rules.is_object())
    return absl::InvalidArgumentError("grammar's rule block is not JSON");
  const nlohmann::json& task = rules["task"];
  if (!task.is_array() || task.empty() || !task[0].is_object() || !task[0]["rhs"].is_string()) {
    return absl::InvalidArgumentError("grammar has no 'task' rule");
  }
  return task[0]["rhs"].get<std::string>();
}

bool HasAll(const std::string& grammar, absl::Span<const char* const> markers,
            const char** missing) {
  for (const char* m : markers) {
    if (!absl::StrContains(grammar, m)) {
      *missing = m;
      return false;
    }
  }
  return true;
}

absl::StatusOr<GrammarVersion> DetectGrammar(const std::string& grammar) {
  const char* missing = nullptr;
  if (!HasAll(grammar, kGrammarCommon, &missing)) {
    return absl::InvalidArgumentError(
        absl::StrCat("grammar is not ALFWorld's (it lacks ", missing, ")"));
  }
  const char* missing_212 = nullptr;
  if (HasAll(grammar, kGrammar211Only, &missing)) return GrammarVersion::k2_1_1;
  if (HasAll(grammar, kGrammar212Only, &missing_212)) return GrammarVersion::k2_1_2;
  return absl::InvalidArgumentError(
      absl::StrCat("grammar is neither ALFWorld's 2.1.1 grammar (it lacks ", missing,
                   ") nor its 2.1.2+ one (it lacks ", missing_212, ")"));
}

absl::Status CheckDomain(const std::string& domain, GrammarVersion version) {
  absl::StatusOr<Sexpr> parsed = ParseSexpr(domain);
  if (!parsed.ok()) return parsed.status();
  if (parsed->Head() != "define" || parsed->items.size() < 2 || !parsed->items[1].is_list ||
      parsed->items[1].items.size() != 2 || !parsed->items[1].items[1].IsAtom("alfred")) {
    return absl::InvalidArgumentError("pddl_domain is not ALFWorld's (domain alfred)");
  }
  std::vector<std::string> actions;
  for (const Sexpr& s : parsed->items) {
    if (s.Head() == ":action" && s.items.size() > 1) actions.push_back(s.items[1].atom);
  }
  std::sort(actions.begin(), actions.end());
  std::vector<std::string> expected = {
      "cleanobject",  "closeobject", "coolobject",  "examineobject", "examinereceptacle",
      "gotolocation", "heatobject",  "inventory",   "look",          "openobject",
      "pickupobject", "putobject",   "sliceobject", "toggleobject"};
  if (version == GrammarVersion::k2_1_2) expected.insert(expected.begin() + 6, "help");
  if (actions != expected) {
    return absl::InvalidArgumentError(absl::StrCat("pddl_domain's actions are not alfred.pddl's ",
                                                   expected.size(), " (",
                                                   GrammarVersionName(version), ")"));
  }
  return absl::OkStatus();
}

absl::StatusOr<Problem> BuildProblem(const std::string& problem_text) {
  absl::StatusOr<Sexpr> parsed = ParseSexpr(problem_text);
  if (!parsed.ok()) return parsed.status();
  if (parsed->Head() != "define")
    return absl::InvalidArgumentError("pddl_problem is not (define ...)");
  ProblemBuilder b;
  const Sexpr *objects = nullptr, *init = nullptr, *goal = nullptr;
  for (const Sexpr& s : parsed->items) {
    if (s.Head() == ":objects") objects = &s;
    if (s.Head() == ":init") init = &s;
    if (s.Head() == ":goal") goal = &s;
  }
  if (objects == nullptr || init == nullptr || goal == nullptr || goal->items.size() != 2) {
    return absl::InvalidArgumentError("pddl_problem lacks :objects, :init or a :goal formula");
  }
  if (absl::Status s = b.AddObjects(*objects); !s.ok()) return s;
  if (absl::Status s = b.Index(); !s.ok()) return s;
  if (absl::Status s = b.AddInit(*init); !s.ok()) return s;
  absl::StatusOr<Formula> g = b.ParseFormula(goal->items[1], {});
  if (!g.ok()) return g.status();
  b.problem().goal = *std::move(g);
  return std::move(b.problem());
}

}  // namespace

absl::string_view GrammarVersionName(GrammarVersion v) {
  return v == GrammarVersion::k2_1_1 ? "2.1.1" : "2.1.2+";
}

std::vector<std::string> DemangleNames(const std::vector<std::string>& sorted_ids) {
  auto base_name = [](const std::string& id) -> std::pair<std::string, bool> {
    const size_t bar = id.find("_bar_");
    if (bar == std::string::npos) {
      return {absl::StrReplaceAll(
                  id, {{"_minus_", "-"}, {"_plus_", "+"}, {"_dot_", "."}, {"_comma_", ","}}),
              false};
    }
    std::string name = id.substr(0, bar);
    if (absl::StrContains(id, "basin")) name += "basin";
    return {name, true};
  };
  absl::flat_hash_map<std::string, int> remaining;
  for (const std::string& id : sorted_ids) {
    auto [name, numbered] = base_name(id);
    if (numbered) ++remaining[name];
  }
  std::vector<std::string> out;
  out.reserve(sorted_ids.size());
  for (const std::string& id : sorted_ids) {
    auto [name, numbered] = base_name(id);
    // ALFWorld pops numbers from the end of [1..n]: the first id in order gets n.
    out.push_back(numbered ? absl::StrCat(name, " ", remaining[name]--) : absl::StrCat(name, " "));
  }
  return out;
}

absl::StatusOr<Problem> ParseTwPddl(absl::string_view json_text, absl::string_view source) {
  auto fail = [&](const absl::Status& s) {
    return absl::Status(s.code(), absl::StrCat(source, ": ", s.message()));
  };
  nlohmann::json game = nlohmann::json::parse(json_text, nullptr, false);
  if (game.is_discarded()) return fail(absl::InvalidArgumentError("not valid JSON"));
  if (!game.is_object()) return fail(absl::InvalidArgumentError("not a JSON object"));
  for (const char* key : {"pddl_domain", "grammar", "pddl_problem"}) {
    if (!game.contains(key) || !game[key].is_string()) {
      return fail(absl::InvalidArgumentError(absl::StrCat("lacks the string '", key, "'")));
    }
  }
  const std::string grammar = game["grammar"].get<std::string>();
  absl::StatusOr<GrammarVersion> version = DetectGrammar(grammar);
  if (!version.ok()) return fail(version.status());
  if (absl::Status s = CheckDomain(game["pddl_domain"].get<std::string>(), *version); !s.ok())
    return fail(s);
  absl::StatusOr<std::string> task = TaskSentence(grammar);
  if (!task.ok()) return fail(task.status());
  absl::StatusOr<Problem> problem = BuildProblem(game["pddl_problem"].get<std::string>());
  if (!problem.ok()) return fail(problem.status());
  problem->task = *std::move(task);
  problem->grammar = *version;
  return problem;
}

absl::StatusOr<Problem> ParsePddlProblem(const std::string& problem_text, std::string task,
                                         GrammarVersion grammar, absl::string_view source) {
  absl::StatusOr<Problem> problem = BuildProblem(problem_text);
  if (!problem.ok()) {
    return absl::Status(problem.status().code(),
                        absl::StrCat(source, ": ", problem.status().message()));
  }
  problem->task = std::move(task);
  problem->grammar = grammar;
  return problem;
}

absl::StatusOr<Problem> LoadTwPddl(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return absl::NotFoundError(absl::StrCat("cannot open ", path));
  std::stringstream ss;
  ss << in.rdbuf();
  if (!in.good() && !in.eof()) return absl::DataLossError(absl::StrCat("cannot read ", path));
  return ParseTwPddl(ss.str(), path);
}

}  // namespace viper::env::alfred
