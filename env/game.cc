#include "absl/strings/string_view.h"
#include "env/game.h"

#include <algorithm>
#include <cassert>
#include <mutex>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_replace.h"
#include "common/random.h"

namespace viper::env {
namespace {

constexpr std::array<absl::string_view, kNumSplits> kSplitNames = {"train", "valid_seen",
                                                                 "valid_unseen"};
// ALFWorld's valid_seen has 140 games: 35/13/27/16/25/24 by task (the facts file gives only the
// total, so the per-task split is ALFWorld's published one).
constexpr std::array<int, kNumTaskTypes> kValidSeenPerTask = {35, 13, 27, 16, 25, 24};
// Objects a single receptacle shows at most (keeps frames legible).
constexpr int kReceptacleCapacity = 6;

int MinRequiredInstances(TaskType t) { return t == TaskType::kPickTwo ? 2 : 1; }

FloorPlan BuildFloorPlan(RoomType room, int local_index) {
  const Catalog& cat = Catalog::Get();
  FloorPlan plan;
  plan.room = room;
  plan.local_index = local_index;
  plan.number = FloorPlanNumberBase(room) + local_index + 1;
  plan.style_seed = MixSeed(StableHash("floorplan"), static_cast<uint64_t>(room), local_index);
  Rng rng(plan.style_seed);
  for (const FurnitureSpec& spec : cat.furniture(room)) {
    if (spec.presence < 1.0 && !rng.Bernoulli(spec.presence)) continue;
    const int n = rng.UniformInt(spec.min_count, spec.max_count);
    for (int k = 1; k <= n; ++k) {
      plan.receptacles.push_back({spec.receptacle_type, k,
                                  absl::StrCat(cat.receptacle(spec.receptacle_type).lower, " ", k)});
    }
  }
  std::sort(plan.receptacles.begin(), plan.receptacles.end(),
            [&](const ReceptacleInstance& a, const ReceptacleInstance& b) {
              const std::string& la = cat.receptacle(a.type).lower;
              const std::string& lb = cat.receptacle(b.type).lower;
              return la != lb ? la < lb : a.number < b.number;
            });
  if (room == RoomType::kLivingRoom || room == RoomType::kBedroom) {
    // Each lamp type stands at most once, at a receptacle drawn by the lamp prior.
    auto place_lamp = [&](LampType lamp) {
      std::vector<double> w;
      for (const auto& r : plan.receptacles) w.push_back(cat.LampPrior(lamp, r.type));
      const int at = rng.Weighted(w);
      if (at < 0) return false;
      plan.lamps.push_back({lamp, 1, at, absl::StrCat(LampTypeName(lamp), " 1")});
      return true;
    };
    bool any = false;
    if (rng.Bernoulli(0.75)) any |= place_lamp(LampType::kDeskLamp);
    if (rng.Bernoulli(0.5)) any |= place_lamp(LampType::kFloorLamp);
    if (!any && !place_lamp(LampType::kDeskLamp)) place_lamp(LampType::kFloorLamp);
    assert(!plan.lamps.empty());
  }
  return plan;
}

struct Placement {
  std::vector<int> load;  // objects per receptacle instance
  std::vector<ObjectInstance> objects;
};

// Draws a receptacle instance for an object by the placement prior; -1 if none fits.
int DrawReceptacle(const FloorPlan& plan, int obj_type, int excluded_type, const Placement& p, Rng& rng) {
  const Catalog& cat = Catalog::Get();
  std::vector<double> w(plan.receptacles.size(), 0.0);
  for (size_t i = 0; i < plan.receptacles.size(); ++i) {
    const int rt = plan.receptacles[i].type;
    if (rt == excluded_type || p.load[i] >= kReceptacleCapacity) continue;
    w[i] = cat.PlacementPrior(obj_type, rt);
  }
  return rng.Weighted(w);
}

// Adds up to `count` instances of `type` (numbered from 1), each on a receptacle drawn by the
// placement prior, never one of `excluded_type`; stops at the first that fits nowhere. Returns how
// many were placed.
int AddInstances(const FloorPlan& plan, int type, int count, int excluded_type, Rng& rng,
                 Placement* placement) {
  const Catalog& cat = Catalog::Get();
  int placed = 0;
  for (int k = 0; k < count; ++k) {
    const int at = DrawReceptacle(plan, type, excluded_type, *placement, rng);
    if (at < 0) break;
    ++placement->load[at];
    ++placed;
    placement->objects.push_back(
        {type, placed, at, absl::StrCat(cat.object(type).lower, " ", placed)});
  }
  return placed;
}

// The floor plans a split draws from: the held-out ones for valid_unseen, the others otherwise.
std::vector<int> FloorPlanPool(Split split) {
  std::vector<int> pool;
  for (int i = 0; i < kFloorPlansPerRoomType; ++i) {
    if (IsHeldOutFloorPlan(i) == (split == Split::kValidUnseen)) pool.push_back(i);
  }
  return pool;
}

// Whether some receptacle of the plan, other than those of `excluded_type`, may hold `obj`.
bool PlanAccepts(const FloorPlan& plan, int obj, int excluded_type) {
  const Catalog& cat = Catalog::Get();
  for (const auto& r : plan.receptacles) {
    if (r.type != excluded_type && cat.PlacementPrior(obj, r.type) > 0) return true;
  }
  return false;
}

// Whether the object type can take the task's step (heat, cool, clean) with this plan's
// appliances; other task types take any object.
bool ObjectSuitsTask(TaskType task_type, int obj, const FloorPlan& plan) {
  const Catalog& cat = Catalog::Get();
  const ObjectTypeInfo& info = cat.object(obj);
  switch (task_type) {
    case TaskType::kHeat:
      return info.heatable && plan.CountOfType(cat.heat_receptacle()) != 0;
    case TaskType::kCool:
      return info.coolable && plan.CountOfType(cat.cool_receptacle()) != 0;
    case TaskType::kClean: {
      bool has_cleaner = false;
      for (int c : cat.clean_receptacles()) has_cleaner |= plan.CountOfType(c) > 0;
      return info.cleanable && has_cleaner;
    }
    default:
      return true;
  }
}

// The appliances that do the task's step (microwave, fridge, sinks) are never its destination.
bool IsTaskAppliance(TaskType task_type, int receptacle_type) {
  const Catalog& cat = Catalog::Get();
  if (task_type == TaskType::kHeat && receptacle_type == cat.heat_receptacle()) return true;
  if (task_type == TaskType::kCool && receptacle_type == cat.cool_receptacle()) return true;
  return task_type == TaskType::kClean &&
         std::find(cat.clean_receptacles().begin(), cat.clean_receptacles().end(),
                   receptacle_type) != cat.clean_receptacles().end();
}

// The receptacle types of the plan, each once in the plan's order, that can be `obj`'s
// destination; the object must be able to start somewhere else.
void AddDestinations(TaskType task_type, int obj, const FloorPlan& plan,
                     std::vector<std::pair<int, int>>* pairs) {
  const Catalog& cat = Catalog::Get();
  std::vector<int> seen_types;
  for (const auto& r : plan.receptacles) {
    const int rt = r.type;
    if (std::find(seen_types.begin(), seen_types.end(), rt) != seen_types.end()) continue;
    seen_types.push_back(rt);
    if (cat.PlacementPrior(obj, rt) <= 0) continue;
    if (IsTaskAppliance(task_type, rt)) continue;
    if (!PlanAccepts(plan, obj, rt)) continue;
    pairs->push_back({obj, rt});
  }
}

// Candidate (object type, destination) pairs for the task type in this floor plan, in a fixed
// order (the draw among them must reproduce). look_at_obj_in_light's destination is a lamp,
// encoded as -1 - lamp type.
std::vector<std::pair<int, int>> CandidatePairs(TaskType task_type, RoomType room,
                                                const FloorPlan& plan) {
  const Catalog& cat = Catalog::Get();
  std::vector<std::pair<int, int>> pairs;
  for (int obj : cat.room_objects(room)) {
    if (!ObjectSuitsTask(task_type, obj, plan)) continue;
    if (task_type == TaskType::kLookInLight) {
      if (PlanAccepts(plan, obj, -1)) {
        for (const auto& lamp : plan.lamps) {
          pairs.push_back({obj, -1 - static_cast<int>(lamp.type)});
        }
      }
      continue;
    }
    AddDestinations(task_type, obj, plan, &pairs);
  }
  return pairs;
}

// The task for a drawn (object, destination) pair, its goal from a drawn template.
Task MakeTask(TaskType task_type, int obj_type, int dest, Rng& rng) {
  const Catalog& cat = Catalog::Get();
  Task task;
  task.type = task_type;
  task.object_type = obj_type;
  const auto& templates = cat.goal_templates(task_type);
  std::string goal = templates[rng.Uniform(templates.size())];
  std::string dest_word;
  if (task_type == TaskType::kLookInLight) {
    task.lamp = static_cast<LampType>(-1 - dest);
    dest_word = std::string(LampTypeName(task.lamp));
    goal =
        absl::StrReplaceAll(goal, {{"{obj}", cat.object(obj_type).lower}, {"{toggle}", dest_word}});
  } else {
    task.receptacle_type = dest;
    dest_word = cat.receptacle(dest).lower;
    goal =
        absl::StrReplaceAll(goal, {{"{obj}", cat.object(obj_type).lower}, {"{recep}", dest_word}});
  }
  task.goal = goal;
  return task;
}

// The objects: the task object (enough instances, none already at the destination) plus
// distractor types drawn from what this room holds; nullopt when too few task objects fit.
std::optional<std::vector<ObjectInstance>> PlaceObjects(const FloorPlan& plan, RoomType room,
                                                        const Task& task, Rng& rng) {
  const Catalog& cat = Catalog::Get();
  Placement placement;
  placement.load.assign(plan.receptacles.size(), 0);
  const int needed = MinRequiredInstances(task.type);
  const int task_count = needed + (rng.Bernoulli(0.35) ? 1 : 0);
  if (AddInstances(plan, task.object_type, std::min(task_count, cat.max_instances_per_type()),
                   task.receptacle_type, rng, &placement) < needed) {
    return std::nullopt;
  }
  std::vector<int> others;
  for (int o : cat.room_objects(room)) {
    if (o != task.object_type && PlanAccepts(plan, o, -1)) others.push_back(o);
  }
  rng.Shuffle(others);
  // Distractor types and instances per type as in the real game files: ~43 objects in a kitchen,
  // ~16-22 elsewhere; 1.8 instances per type on average, up to 7.
  static constexpr std::array<std::pair<int, int>, kNumRoomTypes> kDistractorTypes = {
      {{15, 24}, {9, 13}, {9, 14}, {6, 9}}};
  const auto [fewest, most] = kDistractorTypes[static_cast<int>(room)];
  const int n_types = std::min<int>(others.size(), rng.UniformInt(fewest, most));
  for (int i = 0; i < n_types; ++i) {
    const double u = rng.UniformReal();
    const int count = u < 0.5 ? 1 : u < 0.78 ? 2 : u < 0.92 ? 3 : rng.UniformInt(4, 7);
    AddInstances(plan, others[i], count, -1, rng, &placement);
  }
  return std::move(placement.objects);
}

// ALFWorld's game name: <task type>-<Object>-None-<Destination>-<floor plan>/<split>_<index>.
std::string GameName(const Task& task, const FloorPlan& plan, Split split, int index) {
  const Catalog& cat = Catalog::Get();
  const std::string dest_name = task.type == TaskType::kLookInLight
                                    ? (task.lamp == LampType::kDeskLamp ? "DeskLamp" : "FloorLamp")
                                    : cat.receptacle(task.receptacle_type).name;
  return absl::StrFormat("%s-%s-None-%s-%d/%s_%04d", TaskTypeName(task.type),
                         cat.object(task.object_type).name, dest_name, plan.number,
                         SplitName(split), index);
}

}  // namespace

absl::string_view SplitName(Split s) { return kSplitNames[static_cast<int>(s)]; }

absl::StatusOr<Split> ParseSplit(absl::string_view name) {
  for (int i = 0; i < kNumSplits; ++i) {
    if (name == kSplitNames[i]) return static_cast<Split>(i);
  }
  return absl::InvalidArgumentError(
      absl::StrCat("unknown split '", name, "' (expected train, valid_seen or valid_unseen)"));
}

bool IsHeldOutFloorPlan(int local_index) { return local_index % 5 == 2; }  // 3, 8, ..., 28

int FloorPlan::CountOfType(int receptacle_type) const {
  int n = 0;
  for (const auto& r : receptacles) n += r.type == receptacle_type;
  return n;
}

const FloorPlan& GetFloorPlan(RoomType room, int local_index) {
  static std::once_flag once;
  static std::vector<FloorPlan>* plans = nullptr;
  std::call_once(once, [] {
    plans = new std::vector<FloorPlan>();
    for (int r = 0; r < kNumRoomTypes; ++r) {
      for (int i = 0; i < kFloorPlansPerRoomType; ++i) {
        plans->push_back(BuildFloorPlan(static_cast<RoomType>(r), i));
      }
    }
  });
  assert(local_index >= 0 && local_index < kFloorPlansPerRoomType);
  return (*plans)[static_cast<int>(room) * kFloorPlansPerRoomType + local_index];
}

absl::StatusOr<GameSet> GameSet::Create(Split split, uint64_t seed) {
  const Catalog& cat = Catalog::Get();
  GameSet set;
  set.split_ = split;
  set.seed_ = seed;
  for (int t = 0; t < kNumTaskTypes; ++t) {
    const TaskType tt = static_cast<TaskType>(t);
    switch (split) {
      case Split::kTrain: set.counts_[t] = cat.train_per_task_fact(tt); break;
      case Split::kValidSeen: set.counts_[t] = kValidSeenPerTask[t]; break;
      case Split::kValidUnseen: set.counts_[t] = cat.valid_unseen_per_task_fact(tt); break;
    }
    set.task_of_index_.insert(set.task_of_index_.end(), set.counts_[t], tt);
  }
  if (set.size() != cat.split_size_fact(SplitName(split))) {
    return absl::InternalError(absl::StrCat("split ", SplitName(split), " has ", set.size(),
                                            " games, facts say ", cat.split_size_fact(SplitName(split))));
  }
  // Interleave task types so that any prefix (--limit N) covers every type in proportion.
  Rng rng(MixSeed(seed, StableHash("task-order"), static_cast<uint64_t>(split)));
  rng.Shuffle(set.task_of_index_);
  return set;
}

absl::StatusOr<Game> GameSet::Generate(int index) const {
  if (index < 0 || index >= size()) {
    return absl::OutOfRangeError(absl::StrCat("game ", index, " is out of range for split ",
                                              SplitName(split_), " (0..", size() - 1, ")"));
  }
  const TaskType task_type = task_of_index_[index];
  Game game;
  game.split = split_;
  game.index = index;
  game.seed = MixSeed(seed_, static_cast<uint64_t>(split_) + 1, static_cast<uint64_t>(index));
  // Every draw below comes from this one generator, in this order: changing either changes the
  // games that tests and the quickstart expect.
  Rng rng(game.seed);
  const std::vector<int> plan_pool = FloorPlanPool(split_);
  const auto& rooms = Catalog::Get().task_rooms(task_type);
  // Some floor plans cannot host the task (no fitting object or destination): draw another.
  for (int attempt = 0; attempt < 1000; ++attempt) {
    const RoomType room = rooms[rng.Uniform(rooms.size())];
    const FloorPlan& plan = GetFloorPlan(room, plan_pool[rng.Uniform(plan_pool.size())]);
    const std::vector<std::pair<int, int>> pairs = CandidatePairs(task_type, room, plan);
    if (pairs.empty()) continue;
    const auto [obj_type, dest] = pairs[rng.Uniform(pairs.size())];
    Task task = MakeTask(task_type, obj_type, dest, rng);
    std::optional<std::vector<ObjectInstance>> objects = PlaceObjects(plan, room, task, rng);
    if (!objects) continue;
    game.name = GameName(task, plan, split_, index);
    game.plan = &plan;
    game.objects = std::move(*objects);
    game.task = std::move(task);
    return game;
  }
  return absl::InternalError(
      absl::StrCat("could not generate game ", index, " of ", SplitName(split_)));
}

}  // namespace viper::env
