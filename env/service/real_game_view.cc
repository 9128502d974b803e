#include "env/service/real_game_view.h"

#include <algorithm>
#include <functional>

#include "absl/container/flat_hash_map.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "env/catalog.h"

namespace viper::env {
namespace {

using alfred::Kind;
using alfred::Pred;

// "drawer 3" -> ("drawer", 3); names without a number give 0.
std::pair<std::string, int> SplitName(const std::string& name) {
  const size_t space = name.rfind(' ');
  int number = 0;
  if (space == std::string::npos || !absl::SimpleAtoi(name.substr(space + 1), &number))
    return {name, 0};
  return {name.substr(0, space), number};
}

// ALFWorld scene numbers: 1-30 kitchens, 201-230 living rooms, 301-330 bedrooms, 401-430 bathrooms.
RoomType RoomOfScene(const std::string& scene_name, int* number) {
  const std::string task_dir = scene_name.substr(0, scene_name.find('/'));
  *number = 0;
  absl::SimpleAtoi(task_dir.substr(task_dir.rfind('-') + 1), number);
  if (*number >= 400) return RoomType::kBathroom;
  if (*number >= 300) return RoomType::kBedroom;
  if (*number >= 200) return RoomType::kLivingRoom;
  return RoomType::kKitchen;
}

}  // namespace

RealGameView::RealGameView(const alfred::Problem& problem, const std::string& scene_name)
    : plan_(std::make_unique<FloorPlan>()) {
  const Catalog& cat = Catalog::Get();
  int scene_number = 0;
  plan_->room = RoomOfScene(scene_name, &scene_number);
  plan_->number = scene_number;
  plan_->style_seed = std::hash<std::string>()(scene_name);
  receptacle_of_.assign(problem.count(Kind::kReceptacle), -1);
  for (int r = 0; r < problem.count(Kind::kReceptacle); ++r) {
    const auto [type_name, number] = SplitName(problem.of(Kind::kReceptacle)[r].name);
    const int type = cat.FindReceptacle(type_name);
    if (type < 0) continue;
    receptacle_of_[r] = static_cast<int>(plan_->receptacles.size());
    plan_->receptacles.push_back({type, number, problem.of(Kind::kReceptacle)[r].name});
  }
  // Where each real object starts: its first receptacle, or (floor lamps) the first receptacle
  // at its location.
  const int objects = problem.count(Kind::kObject);
  std::vector<int> first_receptacle(objects, -1), location(objects, -1);
  std::vector<std::vector<int>> receptacles_at(problem.count(Kind::kLocation));
  for (const auto& [pred, a] : problem.init) {
    if (pred == Pred::kInReceptacle && first_receptacle[a[0]] < 0) first_receptacle[a[0]] = a[1];
    if (pred == Pred::kObjectAtLocation && location[a[0]] < 0) location[a[0]] = a[1];
    if (pred == Pred::kReceptacleAtLocation) receptacles_at[a[1]].push_back(a[0]);
  }
  object_of_.assign(objects, -1);
  lamp_of_.assign(objects, -1);
  for (int o = 0; o < objects; ++o) {
    const auto [type_name, number] = SplitName(problem.of(Kind::kObject)[o].name);
    if (number == 0) continue;  // a type-name constant, never an entity
    int at = first_receptacle[o];
    if (at < 0 && location[o] >= 0 && !receptacles_at[location[o]].empty()) {
      at =
          *std::min_element(receptacles_at[location[o]].begin(), receptacles_at[location[o]].end());
    }
    const int drawn_at = at >= 0 ? receptacle_of_[at] : -1;
    if (type_name == "desklamp" || type_name == "floorlamp") {
      if (drawn_at < 0) continue;
      lamp_of_[o] = static_cast<int>(plan_->lamps.size());
      plan_->lamps.push_back({type_name == "desklamp" ? LampType::kDeskLamp : LampType::kFloorLamp,
                              number, drawn_at, problem.of(Kind::kObject)[o].name});
      continue;
    }
    const int type = cat.FindObject(type_name);
    if (type < 0 || first_receptacle[o] < 0 || drawn_at < 0)
      continue;  // fixtures: windows, paintings...
    object_of_[o] = static_cast<int>(game_.objects.size());
    game_.objects.push_back({type, number, drawn_at, problem.of(Kind::kObject)[o].name});
  }
  game_.name = scene_name;
  game_.plan = plan_.get();
  game_.task.goal = problem.task;
}

RealGameView::RealGameView(const alfred::Problem& problem, const Game& generated)
    : plan_(std::make_unique<FloorPlan>(*generated.plan)), game_(generated) {
  game_.plan = plan_.get();
  absl::flat_hash_map<std::string, int> receptacle_named, object_named, lamp_named;
  for (size_t i = 0; i < plan_->receptacles.size(); ++i) receptacle_named[plan_->receptacles[i].name] = i;
  for (size_t i = 0; i < plan_->lamps.size(); ++i) lamp_named[plan_->lamps[i].name] = i;
  for (size_t i = 0; i < game_.objects.size(); ++i) object_named[game_.objects[i].name] = i;
  auto find = [](const absl::flat_hash_map<std::string, int>& m, const std::string& name) {
    const auto it = m.find(name);
    return it == m.end() ? -1 : it->second;
  };
  for (const alfred::Entity& r : problem.of(Kind::kReceptacle)) {
    receptacle_of_.push_back(find(receptacle_named, r.name));
  }
  for (const alfred::Entity& o : problem.of(Kind::kObject)) {
    object_of_.push_back(find(object_named, o.name));
    lamp_of_.push_back(find(lamp_named, o.name));
  }
}

void RealGameView::Show(const alfred::AlfredGame& game, HouseholdEnv& env) const {
  const alfred::AlfredState& s = game.state();
  const int receptacles = static_cast<int>(receptacle_of_.size());
  std::vector<ObjectState> objects(game_.objects.size());
  int held = -1;
  for (size_t o = 0; o < object_of_.size(); ++o) {
    const int drawn = object_of_[o];
    if (drawn < 0) continue;
    ObjectState& st = objects[drawn];
    st.hot = s.hot[o];
    st.cold = s.cool[o];
    st.clean = s.clean[o];
    st.location = kMiddleOfRoom;  // in no drawn receptacle: not drawn
    if (s.held[o]) {
      st.location = kHeld;
      held = drawn;
      continue;
    }
    for (int r = 0; r < receptacles; ++r) {
      if (s.in_receptacle[o * receptacles + r] && receptacle_of_[r] >= 0) {
        st.location = receptacle_of_[r];
        break;
      }
    }
  }
  std::vector<bool> open(plan_->receptacles.size(), false);
  for (int r = 0; r < receptacles; ++r) {
    if (receptacle_of_[r] >= 0) open[receptacle_of_[r]] = s.opened[r];
  }
  std::vector<bool> lamp_on(plan_->lamps.size(), false);
  for (size_t o = 0; o < lamp_of_.size(); ++o) {
    if (lamp_of_[o] >= 0) lamp_on[lamp_of_[o]] = s.toggled[o];  // "You turn on" whenever used
  }
  const int facing = game.facing_receptacle();
  const int location =
      facing >= 0 && receptacle_of_[facing] >= 0 ? receptacle_of_[facing] : kMiddleOfRoom;
  env.ShowState(game_, location, held, std::move(objects), std::move(open), std::move(lamp_on));
}

}  // namespace viper::env
