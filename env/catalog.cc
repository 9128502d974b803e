#include "absl/strings/string_view.h"
#include "env/catalog.h"

#include <cassert>
#include <cstdio>
#include <cstdlib>
#include <cctype>
#include <stdexcept>

#include "absl/strings/ascii.h"
#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "nlohmann/json.hpp"

namespace viper::env {

extern const char kAlfworldFactsJson[];  // generated from data/alfworld_facts.json

namespace {

constexpr std::array<absl::string_view, kNumTaskTypes> kTaskNames = {
    "pick_and_place_simple",          "look_at_obj_in_light",
    "pick_clean_then_place_in_recep", "pick_heat_then_place_in_recep",
    "pick_cool_then_place_in_recep",  "pick_two_obj_and_place"};
constexpr std::array<absl::string_view, kNumTaskTypes> kTaskShortNames = {"Pick", "Look",  "Clean",
                                                                        "Heat", "Cool", "Pick2"};
constexpr std::array<absl::string_view, kNumRoomTypes> kRoomNames = {"Kitchen", "LivingRoom",
                                                                   "Bedroom", "Bathroom"};

// Furniture per room type: (receptacle, min, max, presence). Our own choice, shaped like ALFRED's
// scenes: every kitchen can heat, cool and clean; every bathroom can clean. The counts follow the
// real game files (../shared/alfworld: valid_seen and the train sample, per room type): kitchens
// ~34 receptacles (~14 cabinets, ~6 drawers, ~4 stove burners), the other rooms ~14-15.
struct FurnitureRow {
  const char* type;
  int min_count, max_count;
  double presence;
};
const std::vector<std::vector<FurnitureRow>> kFurniture = {
    // Kitchen
    {{"Cabinet", 6, 22, 1.0}, {"CounterTop", 1, 3, 1.0}, {"Drawer", 2, 10, 0.95},
     {"Fridge", 1, 1, 1.0}, {"Microwave", 1, 1, 1.0}, {"SinkBasin", 1, 1, 1.0},
     {"StoveBurner", 3, 5, 1.0}, {"CoffeeMachine", 1, 1, 1.0}, {"DiningTable", 1, 2, 0.55},
     {"GarbageCan", 1, 1, 1.0}, {"Shelf", 1, 3, 0.15}, {"Toaster", 1, 1, 0.9}},
    // LivingRoom
    {{"ArmChair", 1, 2, 0.95}, {"Sofa", 1, 1, 1.0}, {"CoffeeTable", 1, 2, 0.8},
     {"SideTable", 1, 3, 0.75}, {"DiningTable", 1, 1, 0.5}, {"Drawer", 2, 10, 0.75},
     {"Cabinet", 2, 6, 0.1}, {"Shelf", 2, 10, 0.4}, {"GarbageCan", 1, 1, 1.0},
     {"TVStand", 1, 1, 0.5}, {"Ottoman", 1, 1, 0.2}, {"Safe", 1, 1, 0.05}, {"Dresser", 1, 1, 0.35}},
    // Bedroom
    {{"Bed", 1, 1, 1.0}, {"Desk", 1, 1, 0.7}, {"Dresser", 1, 1, 0.5}, {"Drawer", 2, 10, 0.95},
     {"Shelf", 2, 6, 0.65}, {"SideTable", 1, 2, 0.65}, {"GarbageCan", 1, 1, 1.0},
     {"LaundryHamper", 1, 1, 0.3}, {"Safe", 1, 1, 0.15}, {"ArmChair", 1, 2, 0.25}},
    // Bathroom
    {{"Toilet", 1, 1, 1.0}, {"ToiletPaperHanger", 1, 1, 1.0}, {"TowelHolder", 1, 2, 1.0},
     {"HandTowelHolder", 1, 2, 1.0}, {"SinkBasin", 1, 2, 1.0}, {"BathtubBasin", 1, 1, 0.75},
     {"Cabinet", 2, 6, 0.5}, {"CounterTop", 1, 1, 0.85}, {"Drawer", 2, 6, 0.55},
     {"GarbageCan", 1, 1, 1.0}, {"Shelf", 1, 3, 0.3}},
};

// Movable object types that occur in each room type.
const std::vector<std::vector<const char*>> kRoomObjects = {
    {"Apple", "Bowl", "Bread", "ButterKnife", "Cup", "DishSponge", "Egg", "Fork", "Glassbottle",
     "Kettle", "Knife", "Ladle", "Lettuce", "Mug", "Pan", "PepperShaker", "Plate", "Pot", "Potato",
     "SaltShaker", "SoapBottle", "Spatula", "Spoon", "Tomato", "WineBottle"},
    {"Book", "Bowl", "Box", "CellPhone", "CreditCard", "KeyChain", "Laptop", "Newspaper", "Pillow",
     "RemoteControl", "Statue", "Vase", "Watch", "TissueBox", "WateringCan", "Plate"},
    {"AlarmClock", "BaseballBat", "BasketBall", "Book", "Bowl", "Box", "CD", "CellPhone",
     "CreditCard", "KeyChain", "Laptop", "Mug", "Pen", "Pencil", "Pillow", "TennisRacket", "Cloth",
     "Statue", "Vase", "Watch"},
    {"Candle", "Cloth", "DishSponge", "HandTowel", "SoapBar", "SoapBottle", "SprayBottle",
     "TissueBox", "ToiletPaper", "Towel", "Plunger"},
};

// Where each object type typically is, most likely first. Weights fall off with rank; any other
// accepting receptacle keeps a small weight, so the typical places are priors, not certainties.
const std::vector<std::pair<const char*, std::vector<const char*>>> kTypicalPlaces = {
    {"Apple", {"Fridge", "CounterTop", "DiningTable"}},
    {"Bowl", {"Cabinet", "CounterTop", "DiningTable", "Shelf", "CoffeeTable"}},
    {"Bread", {"CounterTop", "DiningTable", "Fridge"}},
    {"ButterKnife", {"Drawer", "CounterTop", "DiningTable"}},
    {"Cup", {"Cabinet", "CounterTop", "DiningTable", "Fridge"}},
    {"DishSponge", {"SinkBasin", "CounterTop", "Cabinet", "BathtubBasin"}},
    {"Egg", {"Fridge", "CounterTop", "DiningTable"}},
    {"Fork", {"Drawer", "CounterTop", "DiningTable"}},
    {"Glassbottle", {"CounterTop", "DiningTable", "Cabinet"}},
    {"Kettle", {"StoveBurner", "CounterTop", "Cabinet"}},
    {"Knife", {"CounterTop", "DiningTable", "Drawer"}},
    {"Ladle", {"Drawer", "CounterTop", "DiningTable"}},
    {"Lettuce", {"Fridge", "CounterTop", "DiningTable"}},
    {"Mug", {"CoffeeMachine", "Cabinet", "CounterTop", "Desk", "Shelf"}},
    {"Pan", {"StoveBurner", "Cabinet", "CounterTop"}},
    {"PepperShaker", {"CounterTop", "Cabinet", "DiningTable"}},
    {"Plate", {"Cabinet", "CounterTop", "DiningTable", "CoffeeTable"}},
    {"Pot", {"StoveBurner", "Cabinet", "CounterTop"}},
    {"Potato", {"Fridge", "CounterTop", "DiningTable"}},
    {"SaltShaker", {"CounterTop", "Cabinet", "DiningTable"}},
    {"SoapBottle", {"CounterTop", "Cabinet", "Toilet", "Shelf"}},
    {"Spatula", {"Drawer", "CounterTop", "DiningTable"}},
    {"Spoon", {"Drawer", "CounterTop", "DiningTable"}},
    {"Tomato", {"Fridge", "CounterTop", "DiningTable"}},
    {"WineBottle", {"Fridge", "CounterTop", "DiningTable"}},
    {"Book", {"Shelf", "Desk", "Bed", "SideTable", "CoffeeTable"}},
    {"Box", {"CoffeeTable", "Sofa", "Shelf", "Dresser"}},
    {"CellPhone", {"Bed", "Desk", "SideTable", "Sofa"}},
    {"CreditCard", {"CoffeeTable", "SideTable", "Desk", "Drawer"}},
    {"KeyChain", {"CoffeeTable", "SideTable", "Desk", "Drawer"}},
    {"Laptop", {"Bed", "Desk", "Sofa", "CoffeeTable"}},
    {"Newspaper", {"Sofa", "CoffeeTable", "SideTable", "ArmChair"}},
    {"Pillow", {"Sofa", "Bed", "ArmChair"}},
    {"RemoteControl", {"CoffeeTable", "Sofa", "ArmChair", "SideTable"}},
    {"Statue", {"Shelf", "CoffeeTable", "SideTable", "Dresser"}},
    {"Vase", {"Shelf", "SideTable", "CoffeeTable", "Dresser"}},
    {"Watch", {"SideTable", "Desk", "Dresser", "Shelf"}},
    {"TissueBox", {"SideTable", "CoffeeTable", "Toilet", "CounterTop"}},
    {"WateringCan", {"Shelf", "SideTable", "Cabinet"}},
    {"AlarmClock", {"Desk", "SideTable", "Dresser", "Shelf"}},
    {"BaseballBat", {"Bed", "SideTable"}},
    {"BasketBall", {"Bed", "Desk"}},
    {"CD", {"Desk", "Drawer", "Shelf", "SideTable"}},
    {"Pen", {"Desk", "SideTable", "Drawer", "Shelf"}},
    {"Pencil", {"Desk", "SideTable", "Drawer", "Shelf"}},
    {"TennisRacket", {"Bed", "Desk"}},
    {"Cloth", {"LaundryHamper", "Dresser", "BathtubBasin", "CounterTop", "Drawer"}},
    {"Candle", {"CounterTop", "Toilet", "Cabinet", "Shelf"}},
    {"HandTowel", {"HandTowelHolder", "CounterTop"}},
    {"SoapBar", {"SinkBasin", "BathtubBasin", "CounterTop", "Toilet"}},
    {"SprayBottle", {"Toilet", "Cabinet", "CounterTop"}},
    {"ToiletPaper", {"ToiletPaperHanger", "Toilet", "Cabinet"}},
    {"Towel", {"TowelHolder"}},
    {"Plunger", {"Cabinet"}},
};
constexpr std::array<double, 5> kRankWeights = {12, 8, 6, 4, 3};
constexpr double kAtypicalWeight = 0.5;

// Lamps stand at tables (desk lamps) or beside seating (floor lamps).
const std::array<std::vector<std::pair<const char*, double>>, 2> kLampPlaces = {{
    {{"Desk", 10}, {"SideTable", 8}, {"Dresser", 5}},
    {{"SideTable", 8}, {"ArmChair", 6}, {"Sofa", 6}, {"Bed", 4}},
}};

// Furniture without an entry in ALFWorld's receptacle table.
const std::vector<const char*> kExtraReceptacles = {"Toaster"};

}  // namespace

absl::string_view TaskTypeName(TaskType t) { return kTaskNames[static_cast<int>(t)]; }
absl::string_view TaskTypeShortName(TaskType t) { return kTaskShortNames[static_cast<int>(t)]; }
bool ParseTaskType(absl::string_view name, TaskType* out) {
  for (int i = 0; i < kNumTaskTypes; ++i) {
    if (name == kTaskNames[i] || absl::EqualsIgnoreCase(name, kTaskShortNames[i])) {
      *out = static_cast<TaskType>(i);
      return true;
    }
  }
  return false;
}
absl::string_view RoomTypeName(RoomType r) { return kRoomNames[static_cast<int>(r)]; }
int FloorPlanNumberBase(RoomType r) {
  constexpr std::array<int, kNumRoomTypes> kBase = {0, 200, 300, 400};
  return kBase[static_cast<int>(r)];
}
absl::string_view LampTypeName(LampType l) { return l == LampType::kDeskLamp ? "desklamp" : "floorlamp"; }

std::string NaturalName(absl::string_view camel) {
  std::string out;
  for (size_t i = 0; i < camel.size(); ++i) {
    const char c = camel[i];
    const bool upper = std::isupper(static_cast<unsigned char>(c));
    // A new word starts at an upper-case letter after a lower-case one, or at the last upper-case
    // letter of an acronym that is followed by lower case ("TVStand" -> "tv stand").
    if (upper && i > 0) {
      const bool prev_lower = std::islower(static_cast<unsigned char>(camel[i - 1]));
      const bool next_lower = i + 1 < camel.size() && std::islower(static_cast<unsigned char>(camel[i + 1]));
      const bool prev_upper = std::isupper(static_cast<unsigned char>(camel[i - 1]));
      if (prev_lower || (prev_upper && next_lower)) out.push_back(' ');
    }
    out.push_back(static_cast<char>(std::tolower(static_cast<unsigned char>(c))));
  }
  return out;
}

std::string PluralNoun(const std::string& noun) {
  auto ends = [&](absl::string_view s) { return absl::EndsWith(noun, s); };
  if (ends("knife")) return noun.substr(0, noun.size() - 2) + "ves";
  if (ends("shelf")) return noun.substr(0, noun.size() - 1) + "ves";
  if (ends("x") || ends("ch") || ends("sh") || ends("ss") || ends("tomato") || ends("potato")) return noun + "es";
  return noun + "s";
}


absl::string_view Article(absl::string_view word) {
  if (word.empty()) return "a";
  switch (word[0]) {
    case 'a': case 'e': case 'i': case 'o': case 'u': return "an";
    default: return "a";
  }
}

const Catalog& Catalog::Get() {
  static const Catalog* const kCatalog = new Catalog();
  return *kCatalog;
}

int Catalog::AddObjectType(const std::string& name) {
  auto it = object_index_.find(name);
  if (it != object_index_.end()) return it->second;
  ObjectTypeInfo info;
  info.name = name;
  info.lower = absl::AsciiStrToLower(name);
  info.natural = NaturalName(name);
  const int id = static_cast<int>(objects_.size());
  objects_.push_back(std::move(info));
  object_index_[name] = id;
  object_index_[objects_.back().lower] = id;
  return id;
}

Catalog::Catalog() {
  // The facts are compiled into the binary; a parse failure is a build defect, not user input.
  const nlohmann::json facts = nlohmann::json::parse(kAlfworldFactsJson);
  const auto& accepts = facts.at("receptacle_accepts");
  for (const auto& [recep, objs] : accepts.items()) {
    for (const auto& o : objs) AddObjectType(o.get<std::string>());
  }
  auto add_receptacle = [&](const std::string& name) {
    ReceptacleTypeInfo info;
    info.name = name;
    info.lower = absl::AsciiStrToLower(name);
    info.natural = NaturalName(name);
    const int id = static_cast<int>(receptacles_.size());
    receptacles_.push_back(std::move(info));
    receptacle_index_[name] = id;
    receptacle_index_[receptacles_.back().lower] = id;
  };
  for (const auto& [recep, objs] : accepts.items()) add_receptacle(recep);
  for (const char* r : kExtraReceptacles) add_receptacle(r);
  for (auto& r : receptacles_) r.accepts.assign(objects_.size(), false);
  for (const auto& [recep, objs] : accepts.items()) {
    auto& info = receptacles_[receptacle_index_.at(recep)];
    for (const auto& o : objs) info.accepts[object_index_.at(o.get<std::string>())] = true;
  }
  for (const auto& r : facts.at("openable")) {
    auto it = receptacle_index_.find(r.get<std::string>());
    if (it != receptacle_index_.end()) receptacles_[it->second].openable = true;
  }
  auto mark = [&](const char* key, bool ObjectTypeInfo::*field) {
    for (const auto& o : facts.at(key)) objects_[object_index_.at(o.get<std::string>())].*field = true;
  };
  mark("heatable", &ObjectTypeInfo::heatable);
  mark("coolable", &ObjectTypeInfo::coolable);
  mark("cleanable", &ObjectTypeInfo::cleanable);
  microwave_ = receptacle_index_.at(facts.at("heat_with").get<std::string>());
  fridge_ = receptacle_index_.at(facts.at("cool_with").get<std::string>());
  for (const auto& r : facts.at("clean_with")) clean_with_.push_back(receptacle_index_.at(r.get<std::string>()));

  for (int t = 0; t < kNumTaskTypes; ++t) {
    const std::string name(kTaskNames[t]);
    for (const auto& r : facts.at("task_room_types").at(name)) {
      for (int k = 0; k < kNumRoomTypes; ++k) {
        if (r.get<std::string>() == kRoomNames[k]) task_rooms_[t].push_back(static_cast<RoomType>(k));
      }
    }
    for (const auto& g : facts.at("goal_templates").at(name)) goal_templates_[t].push_back(g.get<std::string>());
    unseen_per_task_[t] = facts.at("valid_unseen_per_task").at(name).get<int>();
    train_per_task_[t] = facts.at("train_per_task_expert_table_of_the_paper").at(name).at(0).get<int>();
  }
  for (const auto& [split, n] : facts.at("games").items()) split_sizes_[split] = n.get<int>();
  max_instances_ = facts.at("max_instances_per_object_type").get<int>();
  episode_cap_ = facts.at("episode_step_cap_in_the_paper").get<int>();

  for (int r = 0; r < kNumRoomTypes; ++r) {
    for (const auto& row : kFurniture[r]) {
      furniture_[r].push_back({receptacle_index_.at(row.type), row.min_count, row.max_count, row.presence});
    }
    for (const char* o : kRoomObjects[r]) room_objects_[r].push_back(object_index_.at(o));
  }

  prior_.assign(objects_.size(), std::vector<double>(receptacles_.size(), 0.0));
  for (size_t o = 0; o < objects_.size(); ++o) {
    for (size_t r = 0; r < receptacles_.size(); ++r) {
      if (receptacles_[r].accepts[o]) prior_[o][r] = kAtypicalWeight;
    }
  }
  for (const auto& [obj, places] : kTypicalPlaces) {
    const int o = object_index_.at(obj);
    for (size_t rank = 0; rank < places.size(); ++rank) {
      const int r = receptacle_index_.at(places[rank]);
      if (!receptacles_[r].accepts[o]) {
        // Compiled-in table out of step with ALFWorld's facts: a build defect, caught by tests.
        std::fprintf(stderr, "catalog: %s is listed as typical in %s, which does not accept it\n", obj, places[rank]);
        std::abort();
      }
      prior_[o][r] = kRankWeights[std::min(rank, kRankWeights.size() - 1)];
    }
  }
  for (int l = 0; l < 2; ++l) {
    lamp_prior_[l].assign(receptacles_.size(), 0.0);
    for (const auto& [recep, w] : kLampPlaces[l]) lamp_prior_[l][receptacle_index_.at(recep)] = w;
  }
}

int Catalog::FindObject(absl::string_view name) const {
  auto it = object_index_.find(std::string(name));
  return it == object_index_.end() ? -1 : it->second;
}
int Catalog::FindReceptacle(absl::string_view name) const {
  auto it = receptacle_index_.find(std::string(name));
  return it == receptacle_index_.end() ? -1 : it->second;
}
int Catalog::split_size_fact(absl::string_view split) const {
  auto it = split_sizes_.find(std::string(split));
  return it == split_sizes_.end() ? -1 : it->second;
}

}  // namespace viper::env
