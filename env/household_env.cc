#include "absl/strings/string_view.h"
#include "env/household_env.h"

#include <algorithm>
#include <numeric>

#include "absl/strings/ascii.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "absl/strings/str_join.h"

namespace viper::env {
namespace {

constexpr absl::string_view kNothingHappens = "Nothing happens.";

// "a apple 1, a bread 1, and a knife 2" — ALFWorld's list style (always "a", ", and" before the
// last item even for two), "nothing" when empty.
std::string ListText(const std::vector<const std::string*>& names) {
  if (names.empty()) return "nothing";
  std::string out;
  for (size_t i = 0; i < names.size(); ++i) {
    if (i > 0) out += names.size() > 1 && i + 1 == names.size() ? ", and " : ", ";
    absl::StrAppend(&out, "a ", *names[i]);
  }
  return out;
}

std::string Normalise(absl::string_view command) {
  std::string lowered = absl::AsciiStrToLower(absl::StripAsciiWhitespace(command));
  std::vector<absl::string_view> words = absl::StrSplit(lowered, ' ', absl::SkipEmpty());
  return absl::StrJoin(words, " ");
}

}  // namespace

HouseholdEnv::HouseholdEnv(EnvOptions options) : options_(options) {}

bool HouseholdEnv::Accessible(int r) const {
  return !Catalog::Get().receptacle(plan().receptacles[r].type).openable || open_[r];
}

void HouseholdEnv::ShowState(const Game& game, int location, int held, std::vector<ObjectState> objects,
                             std::vector<bool> open, std::vector<bool> lamp_on) {
  game_ = game;
  location_ = location;
  held_ = held;
  objects_ = std::move(objects);
  open_ = std::move(open);
  lamp_on_ = std::move(lamp_on);
  done_ = true;
  admissible_valid_ = false;
}

std::vector<int> HouseholdEnv::ObjectsIn(int r) const {
  std::vector<int> out;
  for (size_t i = 0; i < objects_.size(); ++i) {
    if (objects_[i].location == r) out.push_back(static_cast<int>(i));
  }
  return out;
}

std::vector<int> HouseholdEnv::VisibleObjects() const {
  if (location_ == kMiddleOfRoom || !Accessible(location_)) return {};
  return ObjectsIn(location_);
}

std::vector<int> HouseholdEnv::LampsAt(int r) const {
  std::vector<int> out;
  for (size_t i = 0; i < plan().lamps.size(); ++i) {
    if (plan().lamps[i].receptacle == r) out.push_back(static_cast<int>(i));
  }
  return out;
}

std::string HouseholdEnv::ContentsText(int r) const {
  const std::string& name = plan().receptacles[r].name;
  const bool openable = Catalog::Get().receptacle(plan().receptacles[r].type).openable;
  if (openable && !open_[r]) return absl::StrCat("The ", name, " is closed.");
  std::vector<const std::string*> names;
  for (int l : LampsAt(r)) names.push_back(&plan().lamps[l].name);
  for (int o : ObjectsIn(r)) names.push_back(&game_.objects[o].name);
  if (openable) return absl::StrCat("The ", name, " is open. In it, you see ", ListText(names), ".");
  return absl::StrCat("On the ", name, ", you see ", ListText(names), ".");
}

std::string HouseholdEnv::RoomListingText() const {
  std::vector<const std::string*> names;
  for (const auto& r : plan().receptacles) names.push_back(&r.name);
  return absl::StrCat("You are in the middle of a room. Looking quickly around you, you see ",
                      ListText(names), ".");
}

const std::string& HouseholdEnv::Reset(const Game& game) {
  game_ = game;
  objects_.assign(game_.objects.size(), ObjectState{});
  for (size_t i = 0; i < objects_.size(); ++i) objects_[i].location = game_.objects[i].receptacle;
  open_.assign(plan().receptacles.size(), false);
  lamp_on_.assign(plan().lamps.size(), false);
  location_ = kMiddleOfRoom;
  held_ = -1;
  steps_ = 0;
  done_ = false;
  won_ = false;
  admissible_valid_ = false;
  observation_ = absl::StrCat("-= Welcome to TextWorld, ALFRED! =-\n\n", RoomListingText(),
                              "\n\nYour task is to: ", game_.task.goal, ".");
  return observation_;
}

std::string HouseholdEnv::FormatCommand(const Action& a) const {
  auto obj = [&]() -> const std::string& { return game_.objects[a.object].name; };
  auto rec = [&]() -> const std::string& { return plan().receptacles[a.receptacle].name; };
  switch (a.verb) {
    case Verb::kGoTo: return absl::StrCat("go to ", rec());
    case Verb::kOpen: return absl::StrCat("open ", rec());
    case Verb::kClose: return absl::StrCat("close ", rec());
    case Verb::kTake: return absl::StrCat("take ", obj(), " from ", rec());
    case Verb::kPut:
      return options_.data_version == DataVersion::k2_1_1 ? absl::StrCat("put ", obj(), " in/on ", rec())
                                                          : absl::StrCat("move ", obj(), " to ", rec());
    case Verb::kHeat: return absl::StrCat("heat ", obj(), " with ", rec());
    case Verb::kCool: return absl::StrCat("cool ", obj(), " with ", rec());
    case Verb::kClean: return absl::StrCat("clean ", obj(), " with ", rec());
    case Verb::kUse: return absl::StrCat("use ", plan().lamps[a.lamp].name);
    case Verb::kExamineReceptacle: return absl::StrCat("examine ", rec());
    case Verb::kExamineObject: return absl::StrCat("examine ", obj());
    case Verb::kInventory: return "inventory";
    case Verb::kLook: return "look";
  }
  return "";
}

void HouseholdEnv::BuildAdmissible() {
  const Catalog& cat = Catalog::Get();
  admissible_actions_.clear();
  auto add = [&](Verb v, int obj = -1, int rec = -1, int lamp = -1) {
    admissible_actions_.push_back({v, static_cast<int16_t>(obj), static_cast<int16_t>(rec),
                                   static_cast<int16_t>(lamp)});
  };
  if (!done_) {
    const int n_rec = static_cast<int>(plan().receptacles.size());
    for (int r = 0; r < n_rec; ++r) {
      if (r != location_) add(Verb::kGoTo, -1, r);
    }
    if (location_ != kMiddleOfRoom) {
      const int r = location_;
      const ReceptacleTypeInfo& rt = cat.receptacle(plan().receptacles[r].type);
      if (rt.openable) add(open_[r] ? Verb::kClose : Verb::kOpen, -1, r);
      if (Accessible(r)) {
        if (held_ < 0) {
          for (int o : ObjectsIn(r)) add(Verb::kTake, o, r);
        } else if (rt.accepts[game_.objects[held_].type]) {
          add(Verb::kPut, held_, r);
        }
      }
      if (held_ >= 0) {
        const ObjectTypeInfo& ot = cat.object(game_.objects[held_].type);
        const int t = plan().receptacles[r].type;
        if (t == cat.heat_receptacle() && ot.heatable) add(Verb::kHeat, held_, r);
        if (t == cat.cool_receptacle() && ot.coolable) add(Verb::kCool, held_, r);
        const auto& cleaners = cat.clean_receptacles();
        if (ot.cleanable && std::find(cleaners.begin(), cleaners.end(), t) != cleaners.end()) {
          add(Verb::kClean, held_, r);
        }
      }
      for (int l : LampsAt(r)) add(Verb::kUse, -1, -1, l);
      add(Verb::kExamineReceptacle, -1, r);
    }
    if (held_ >= 0) add(Verb::kExamineObject, held_);
    add(Verb::kInventory);
    add(Verb::kLook);
  }
  std::vector<std::string> texts;
  texts.reserve(admissible_actions_.size());
  for (const Action& a : admissible_actions_) texts.push_back(FormatCommand(a));
  std::vector<int> order(texts.size());
  std::iota(order.begin(), order.end(), 0);
  std::sort(order.begin(), order.end(), [&](int a, int b) { return texts[a] < texts[b]; });
  admissible_.clear();
  std::vector<Action> sorted_actions;
  for (int i : order) {
    admissible_.push_back(std::move(texts[i]));
    sorted_actions.push_back(admissible_actions_[i]);
  }
  admissible_actions_ = std::move(sorted_actions);
  admissible_valid_ = true;
}

const std::vector<std::string>& HouseholdEnv::AdmissibleCommands() {
  if (!admissible_valid_) BuildAdmissible();
  return admissible_;
}

std::string HouseholdEnv::Execute(const Action& a) {
  const Catalog& cat = Catalog::Get();
  auto obj = [&]() -> const std::string& { return game_.objects[a.object].name; };
  auto rec = [&]() -> const std::string& { return plan().receptacles[a.receptacle].name; };
  switch (a.verb) {
    case Verb::kGoTo:
      location_ = a.receptacle;
      return absl::StrCat("You arrive at ", rec(), ". ", ContentsText(a.receptacle));
    case Verb::kOpen:
      open_[a.receptacle] = true;
      return absl::StrCat("You open the ", rec(), ". ", ContentsText(a.receptacle));
    case Verb::kClose:
      open_[a.receptacle] = false;
      return absl::StrCat("You close the ", rec(), ".");
    case Verb::kTake:
      objects_[a.object].location = kHeld;
      held_ = a.object;
      return absl::StrCat("You pick up the ", obj(), " from the ", rec(), ".");
    case Verb::kPut:
      objects_[a.object].location = a.receptacle;
      held_ = -1;
      return options_.data_version == DataVersion::k2_1_1
                 ? absl::StrCat("You put the ", obj(), " in/on the ", rec(), ".")
                 : absl::StrCat("You move the ", obj(), " to the ", rec(), ".");
    case Verb::kHeat:
      objects_[a.object].hot = true;
      objects_[a.object].cold = false;
      return absl::StrCat("You heat the ", obj(), " using the ", rec(), ".");
    case Verb::kCool:
      objects_[a.object].cold = true;
      objects_[a.object].hot = false;
      return absl::StrCat("You cool the ", obj(), " using the ", rec(), ".");
    case Verb::kClean:
      objects_[a.object].clean = true;
      return absl::StrCat("You clean the ", obj(), " using the ", rec(), ".");
    case Verb::kUse: {
      lamp_on_[a.lamp] = !lamp_on_[a.lamp];
      return absl::StrCat("You turn ", lamp_on_[a.lamp] ? "on" : "off", " the ", plan().lamps[a.lamp].name, ".");
    }
    case Verb::kExamineReceptacle:
      return ContentsText(a.receptacle);
    case Verb::kExamineObject: {
      const ObjectState& s = objects_[a.object];
      const std::string& type = cat.object(game_.objects[a.object].type).lower;
      if (s.hot) return absl::StrCat("This is a hot ", type, ".");
      if (s.cold) return absl::StrCat("This is a cold ", type, ".");
      if (s.clean) return absl::StrCat("This is a clean ", type, ".");
      return absl::StrCat("There's nothing special about ", obj(), ".");
    }
    case Verb::kInventory:
      if (held_ < 0) return "You are not carrying anything.";
      return absl::StrCat("You are carrying: a ", game_.objects[held_].name, ".");
    case Verb::kLook:
      if (location_ == kMiddleOfRoom) return RoomListingText();
      return absl::StrCat("You are facing the ", plan().receptacles[location_].name,
                          ". Next to it, you see nothing.");
  }
  return std::string(kNothingHappens);
}

bool HouseholdEnv::CheckGoal() const {
  const Task& task = game_.task;
  if (task.type == TaskType::kLookInLight) {
    if (held_ < 0 || game_.objects[held_].type != task.object_type || location_ < 0) return false;
    for (int l : LampsAt(location_)) {
      if (plan().lamps[l].type == task.lamp && lamp_on_[l]) return true;
    }
    return false;
  }
  std::vector<int> count(plan().receptacles.size(), 0);
  for (size_t i = 0; i < objects_.size(); ++i) {
    const ObjectState& s = objects_[i];
    if (s.location < 0 || game_.objects[i].type != task.object_type) continue;
    if (plan().receptacles[s.location].type != task.receptacle_type) continue;
    if (task.type == TaskType::kClean && !s.clean) continue;
    if (task.type == TaskType::kHeat && !s.hot) continue;
    if (task.type == TaskType::kCool && !s.cold) continue;
    ++count[s.location];
  }
  const int needed = task.type == TaskType::kPickTwo ? 2 : 1;
  return std::any_of(count.begin(), count.end(), [&](int c) { return c >= needed; });
}

StepResult HouseholdEnv::Step(absl::string_view command) {
  StepResult result;
  if (done_) {
    observation_ = std::string(kNothingHappens);
    result.observation = &observation_;
    result.done = true;
    result.won = won_;
    return result;
  }
  if (!admissible_valid_) BuildAdmissible();
  int match = -1;
  for (size_t i = 0; i < admissible_.size() && match < 0; ++i) {
    if (admissible_[i] == command) match = static_cast<int>(i);
  }
  if (match < 0) {
    const std::string normalised = Normalise(command);
    for (size_t i = 0; i < admissible_.size() && match < 0; ++i) {
      if (admissible_[i] == normalised) match = static_cast<int>(i);
    }
  }
  ++steps_;
  if (match >= 0) {
    observation_ = Execute(admissible_actions_[match]);
    admissible_valid_ = false;
    result.admissible = true;
    if (CheckGoal()) {
      won_ = true;
      done_ = true;
      result.reward = 1.0;
    }
  } else {
    observation_ = std::string(kNothingHappens);
  }
  if (steps_ >= options_.episode_cap) done_ = true;
  if (done_) admissible_valid_ = false;
  result.observation = &observation_;
  result.done = done_;
  result.won = won_;
  return result;
}

}  // namespace viper::env
