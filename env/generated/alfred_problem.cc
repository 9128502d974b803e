#include "env/generated/alfred_problem.h"

#include <algorithm>
#include <map>
#include <utility>
#include <vector>

#include "absl/container/flat_hash_map.h"
#include "absl/container/flat_hash_set.h"
#include "absl/strings/ascii.h"
#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "common/random.h"
#include "env/catalog.h"

namespace viper::env {
namespace {

// One named, numbered entity of the scene before it has an id.
struct Named {
  std::string type;  // ALFWorld type, e.g. "SinkBasin"
  std::string name;  // the generator's name, e.g. "sinkbasin 1"
  int number = 0;
  std::string id;  // filled by AssignIds
};

// The text before an id's first "_bar_" (ALFWorld's name for it) and what follows the
// coordinates: basins are "Sink_bar_<x>_bar_<y>_bar_<z>_bar_SinkBasin" in THOR's ids.
std::pair<std::string, std::string> IdPrefixAndSuffix(const std::string& type) {
  if (absl::EndsWith(type, "Basin") && type.size() > 5) {
    return {type.substr(0, type.size() - 5), absl::StrCat("_bar_", type)};
  }
  return {type, ""};
}

std::string Coordinate(int hundredths) {
  return absl::StrFormat("_%s_%02d_dot_%02d", hundredths < 0 ? "minus" : "plus",
                         std::abs(hundredths) / 100, std::abs(hundredths) % 100);
}

// Gives every entity a THOR-style id. Within one ALFWorld name the x coordinates are distinct
// and fixed-width, so the ids sort by x; the smallest x goes to the highest number because
// ALFWorld's demangler numbers a name's ids n..1 in ascending order. Which object is which is
// drawn, so nothing about the goal object follows from its id, its number or its place in a list.
void AssignIds(std::vector<Named*>& entities, Rng& rng) {
  std::map<std::string, std::vector<Named*>> by_name;
  for (Named* e : entities) {
    by_name[absl::AsciiStrToLower(IdPrefixAndSuffix(e->type).first)].push_back(e);
  }
  for (auto& [name, group] : by_name) {
    absl::flat_hash_set<int> used;
    std::vector<int> xs;
    while (xs.size() < group.size()) {
      const int x = rng.UniformInt(0, 999);
      if (used.insert(x).second) xs.push_back(x);
    }
    std::sort(xs.begin(), xs.end());
    std::sort(group.begin(), group.end(),
              [](const Named* a, const Named* b) { return a->number > b->number; });
    for (size_t i = 0; i < group.size(); ++i) {
      const auto [prefix, suffix] = IdPrefixAndSuffix(group[i]->type);
      group[i]->id = absl::StrCat(prefix, "_bar_", Coordinate(xs[i]), "_bar_",
                                  Coordinate(rng.UniformInt(0, 250)), "_bar_",
                                  Coordinate(rng.UniformInt(-400, 400)), suffix);
    }
  }
}

std::string LocationId(int a, int b, int c, int d) {
  auto part = [](int v) { return v < 0 ? absl::StrCat("_minus_", -v) : absl::StrCat(v); };
  return absl::StrCat("loc_bar_", part(a), "_bar_", part(b), "_bar_", part(c), "_bar_", part(d));
}

// Distinct locations: one per receptacle and the agent's start.
std::vector<std::string> DrawLocations(int count, Rng& rng) {
  absl::flat_hash_set<std::string> used;
  std::vector<std::string> out;
  static constexpr int kHorizons[] = {-30, -15, 0, 15, 30, 45, 60};
  while (static_cast<int>(out.size()) < count) {
    std::string id = LocationId(rng.UniformInt(-12, 12), rng.UniformInt(-12, 12),
                                rng.UniformInt(0, 3), kHorizons[rng.Uniform(7)]);
    if (used.insert(id).second) out.push_back(std::move(id));
  }
  return out;
}

std::string GoalFormula(const Task& task) {
  const Catalog& cat = Catalog::Get();
  const std::string obj = absl::StrCat(cat.object(task.object_type).name, "Type");
  if (task.type == TaskType::kLookInLight) {
    const std::string lamp = task.lamp == LampType::kDeskLamp ? "DeskLampType" : "FloorLampType";
    return absl::StrCat(
        "(and (exists (?ot - object ?r - receptacle ?a - agent ?l - location) (and (objectType ?ot ",
        lamp,
        ") (toggleable ?ot) (isToggled ?ot) (receptacleAtLocation ?r ?l) (atLocation ?a ?l) "
        "(inReceptacle ?ot ?r))) (exists (?o - object ?a - agent) (and (objectType ?o ",
        obj, ") (holds ?a ?o))))");
  }
  const std::string recep = absl::StrCat(cat.receptacle(task.receptacle_type).name, "Type");
  if (task.type == TaskType::kPickTwo) {
    return absl::StrCat(
        "(and (exists (?r - receptacle) (exists (?o1 - object) (and (objectType ?o1 ", obj,
        ") (receptacleType ?r ", recep,
        ") (inReceptacle ?o1 ?r) (exists (?o2 - object) (and (not (= ?o1 ?o2)) (objectType ?o2 ",
        obj, ") (receptacleType ?r ", recep, ") (inReceptacle ?o2 ?r)))))))");
  }
  std::string state;  // the changed state a clean/heat/cool task asks for
  switch (task.type) {
    case TaskType::kClean: state = "cleanable ?o) (isClean ?o"; break;
    case TaskType::kHeat: state = "heatable ?o) (isHot ?o"; break;
    case TaskType::kCool: state = "coolable ?o) (isCool ?o"; break;
    default: break;
  }
  return absl::StrCat("(and (exists (?r - receptacle) (exists (?o - object) (and ",
                      state.empty() ? "" : absl::StrCat("(", state, ") "), "(objectType ?o ", obj,
                      ") (receptacleType ?r ", recep, ") (inReceptacle ?o ?r)))))");
}

nlohmann::json TrajData(const Game& game) {
  const Catalog& cat = Catalog::Get();
  const Task& task = game.task;
  const bool look = task.type == TaskType::kLookInLight;
  nlohmann::json params = {
      {"object_target", cat.object(task.object_type).name},
      {"parent_target", look ? "" : cat.receptacle(task.receptacle_type).name},
      {"toggle_target", !look ? "" : (task.lamp == LampType::kDeskLamp ? "DeskLamp" : "FloorLamp")},
      {"mrecep_target", ""},
      {"object_sliced", false},
  };
  const std::string trial = game.name.substr(game.name.find('/') + 1);
  return {{"task_type", std::string(TaskTypeName(task.type))},
          {"pddl_params", params},
          {"scene", {{"floor_plan", absl::StrCat("FloorPlan", game.plan->number)}}},
          {"task_id", trial}};
}

struct Written {
  AlfredGameText text;
  std::vector<std::pair<std::string, std::string>> names;  // (lowercased id, generator's name)
};

absl::StatusOr<Written> Write(const Game& game) {
  if (game.plan == nullptr) return absl::InvalidArgumentError("the game has no floor plan");
  const Catalog& cat = Catalog::Get();
  const FloorPlan& plan = *game.plan;
  Rng rng(MixSeed(game.seed, StableHash("alfred-ids")));

  std::vector<Named> receptacles, lamps, objects;
  for (const ReceptacleInstance& r : plan.receptacles) {
    receptacles.push_back({cat.receptacle(r.type).name, r.name, r.number, ""});
  }
  for (const LampInstance& l : plan.lamps) {
    lamps.push_back({l.type == LampType::kDeskLamp ? "DeskLamp" : "FloorLamp", l.name, l.number, ""});
  }
  for (const ObjectInstance& o : game.objects) {
    objects.push_back({cat.object(o.type).name, o.name, o.number, ""});
  }
  std::vector<Named*> all;
  for (auto* list : {&receptacles, &lamps, &objects}) {
    for (Named& n : *list) all.push_back(&n);
  }
  AssignIds(all, rng);
  const std::vector<std::string> locations = DrawLocations(plan.receptacles.size() + 1, rng);
  const std::string& start = locations.back();

  std::vector<std::string> decl = {"agent1 - agent"};
  std::vector<std::string> facts;
  std::map<std::string, bool> otypes, rtypes;  // sorted, each once
  for (size_t i = 0; i < receptacles.size(); ++i) {
    const ReceptacleTypeInfo& info = cat.receptacle(plan.receptacles[i].type);
    decl.push_back(absl::StrCat(receptacles[i].id, " - receptacle"));
    rtypes[info.name] = true;
    facts.push_back(absl::StrCat("(receptacleType ", receptacles[i].id, " ", info.name, "Type)"));
    if (info.openable) facts.push_back(absl::StrCat("(openable ", receptacles[i].id, ")"));
    facts.push_back(
        absl::StrCat("(receptacleAtLocation ", receptacles[i].id, " ", locations[i], ")"));
  }
  auto place = [&](const std::string& id, int receptacle) {
    facts.push_back(absl::StrCat("(inReceptacle ", id, " ", receptacles[receptacle].id, ")"));
    facts.push_back(absl::StrCat("(objectAtLocation ", id, " ", locations[receptacle], ")"));
  };
  for (size_t i = 0; i < lamps.size(); ++i) {
    decl.push_back(absl::StrCat(lamps[i].id, " - object"));
    otypes[lamps[i].type] = true;
    facts.push_back(absl::StrCat("(objectType ", lamps[i].id, " ", lamps[i].type, "Type)"));
    facts.push_back(absl::StrCat("(toggleable ", lamps[i].id, ")"));
    place(lamps[i].id, plan.lamps[i].receptacle);
  }
  for (size_t i = 0; i < objects.size(); ++i) {
    const ObjectTypeInfo& info = cat.object(game.objects[i].type);
    decl.push_back(absl::StrCat(objects[i].id, " - object"));
    otypes[info.name] = true;
    facts.push_back(absl::StrCat("(objectType ", objects[i].id, " ", info.name, "Type)"));
    facts.push_back(absl::StrCat("(pickupable ", objects[i].id, ")"));
    if (info.cleanable) facts.push_back(absl::StrCat("(cleanable ", objects[i].id, ")"));
    if (info.heatable) facts.push_back(absl::StrCat("(heatable ", objects[i].id, ")"));
    if (info.coolable) facts.push_back(absl::StrCat("(coolable ", objects[i].id, ")"));
    place(objects[i].id, game.objects[i].receptacle);
  }
  // What may go where, for the receptacle and object types of this scene (PutObject reads it).
  for (const auto& [rtype, unused_r] : rtypes) {
    const ReceptacleTypeInfo& r = cat.receptacle(cat.FindReceptacle(rtype));
    for (const auto& [otype, unused_o] : otypes) {
      const int o = cat.FindObject(otype);
      if (o >= 0 && r.accepts[o]) facts.push_back(absl::StrCat("(canContain ", rtype, "Type ", otype, "Type)"));
    }
  }
  facts.push_back(absl::StrCat("(atLocation agent1 ", start, ")"));
  for (const std::string& l : locations) decl.push_back(absl::StrCat(l, " - location"));
  for (const auto& [t, unused] : otypes) decl.push_back(absl::StrCat(t, "Type - otype"));
  for (const auto& [t, unused] : rtypes) decl.push_back(absl::StrCat(t, "Type - rtype"));

  Written w;
  const std::string trial = game.name.substr(game.name.find('/') + 1);
  w.text.pddl_problem = absl::StrCat(
      "\n(define (problem plan_", trial, ")\n(:domain alfred)\n(:objects\n        ",
      absl::StrJoin(decl, "\n        "), "\n        )\n    (:init\n        ",
      absl::StrJoin(facts, "\n        "), "\n        )\n    (:goal\n        ",
      GoalFormula(game.task), "\n        )\n    )\n");
  w.text.task_sentence = absl::StrCat("Your task is to: ", game.task.goal, ".");
  w.text.traj_data = TrajData(game);
  for (const Named* n : all) w.names.emplace_back(absl::AsciiStrToLower(n->id), n->name);
  return w;
}

}  // namespace

absl::StatusOr<AlfredGameText> WriteAlfredProblem(const Game& game) {
  absl::StatusOr<Written> w = Write(game);
  if (!w.ok()) return w.status();
  return std::move(w->text);
}

absl::StatusOr<alfred::Problem> ToAlfredProblem(const Game& game, alfred::GrammarVersion grammar) {
  absl::StatusOr<Written> w = Write(game);
  if (!w.ok()) return w.status();
  absl::StatusOr<alfred::Problem> problem = alfred::ParsePddlProblem(
      w->text.pddl_problem, w->text.task_sentence, grammar, game.name);
  if (!problem.ok()) return problem.status();
  absl::flat_hash_map<std::string, std::string> name_of;
  for (const auto& list : problem->entities) {
    for (const alfred::Entity& e : list) name_of[e.id] = e.name;
  }
  for (const auto& [id, name] : w->names) {
    if (name_of[id] != name) {
      return absl::InternalError(absl::StrCat(game.name, ": ALFWorld would call ", id, " '",
                                              name_of[id], "', the generator calls it '", name,
                                              "'"));
    }
  }
  return problem;
}

}  // namespace viper::env
