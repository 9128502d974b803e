#include "absl/strings/string_view.h"
#include "env/expert.h"

#include <algorithm>

#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "absl/strings/strip.h"

namespace viper::env {
namespace {

// "a apple 1, a bread 1, and a knife 2." -> {"apple 1", "bread 1", "knife 2"}.
std::vector<std::string> ParseList(absl::string_view text) {
  std::vector<std::string> out;
  text = absl::StripSuffix(text, ".");
  if (text == "nothing") return out;
  for (absl::string_view item : absl::StrSplit(text, ", ")) {
    item = absl::StripPrefix(item, "and ");
    item = absl::StripPrefix(item, "a ");
    if (!item.empty()) out.emplace_back(item);
  }
  return out;
}

// Instance number of "apple 3" (0 if none).
int InstanceNumber(const std::string& entity) {
  const size_t space = entity.rfind(' ');
  if (space == std::string::npos) return 0;
  int n = 0;
  return absl::SimpleAtoi(absl::string_view(entity).substr(space + 1), &n) ? n : 0;
}

std::string TypeWord(const std::string& entity) { return entity.substr(0, entity.find(' ')); }

// Text between `start` and the next period (exclusive) — the period ends each sentence.
absl::string_view SentenceAfter(absl::string_view text, absl::string_view start) {
  size_t pos = text.find(start);
  if (pos == absl::string_view::npos) return {};
  text.remove_prefix(pos + start.size());
  return text.substr(0, text.find('.'));
}

}  // namespace

absl::StatusOr<ParsedGoal> ParseGoal(const std::string& goal) {
  const Catalog& cat = Catalog::Get();
  std::vector<std::string> words = absl::StrSplit(goal, ' ', absl::SkipEmpty());
  for (TaskType t : kAllTaskTypes) {
    for (const std::string& tmpl : cat.goal_templates(t)) {
      std::vector<std::string> tw = absl::StrSplit(tmpl, ' ');
      if (tw.size() != words.size()) continue;
      ParsedGoal parsed;
      parsed.type = t;
      bool ok = true;
      for (size_t i = 0; i < tw.size() && ok; ++i) {
        if (tw[i] == "{obj}") parsed.object = words[i];
        else if (tw[i] == "{recep}" || tw[i] == "{toggle}") parsed.destination = words[i];
        else ok = tw[i] == words[i];
      }
      if (ok) return parsed;
    }
  }
  return absl::InvalidArgumentError(absl::StrCat("goal '", goal, "' matches no goal template"));
}

absl::StatusOr<Expert> Expert::Create(const std::string& welcome, DataVersion version) {
  const Catalog& cat = Catalog::Get();
  Expert e;
  e.version_ = version;
  absl::string_view goal_text = SentenceAfter(welcome, "Your task is to: ");
  if (goal_text.empty()) return absl::InvalidArgumentError("welcome text has no 'Your task is to:' line");
  auto goal = ParseGoal(std::string(goal_text));
  if (!goal.ok()) return goal.status();
  e.goal_ = *goal;
  absl::string_view listing = SentenceAfter(welcome, "Looking quickly around you, you see ");
  for (const std::string& name : ParseList(listing)) {
    Place p;
    p.name = name;
    p.type = cat.FindReceptacle(TypeWord(name));
    if (p.type < 0) return absl::InvalidArgumentError(absl::StrCat("unknown receptacle '", name, "' in welcome text"));
    p.openable = cat.receptacle(p.type).openable;
    e.place_index_[name] = static_cast<int>(e.places_.size());
    e.places_.push_back(std::move(p));
  }
  if (e.places_.empty()) return absl::InvalidArgumentError("welcome text lists no receptacles");
  return e;
}

int Expert::FindPlace(const std::string& name) const {
  auto it = place_index_.find(name);
  return it == place_index_.end() ? -1 : it->second;
}

void Expert::RecordContents(int place, const std::string& text) {
  Place& p = places_[place];
  if (absl::StrContains(text, " is closed.")) {
    p.open = false;
    return;
  }
  absl::string_view list = SentenceAfter(text, "you see ");
  if (absl::StrContains(text, " is open.")) p.open = true;
  p.observed = true;
  p.contents = ParseList(list);
}

void Expert::Observe(const std::string& command, const std::string& feedback) {
  if (feedback == "Nothing happens.") return;
  if (absl::StartsWith(command, "go to ")) {
    location_ = FindPlace(command.substr(6));
    if (location_ >= 0) RecordContents(location_, feedback);
  } else if (absl::StartsWith(command, "open ")) {
    if (location_ >= 0) RecordContents(location_, feedback);
  } else if (absl::StartsWith(command, "take ")) {
    const std::string what = command.substr(5, command.find(" from ") - 5);
    holding_ = what;
    transformed_ = false;
    if (location_ >= 0) {
      auto& c = places_[location_].contents;
      c.erase(std::remove(c.begin(), c.end(), what), c.end());
    }
  } else if (absl::StartsWith(command, "put ") || absl::StartsWith(command, "move ")) {
    if (location_ >= 0) places_[location_].contents.push_back(holding_);
    chosen_destination_ = location_;
    holding_.clear();
    ++placed_count_;
  } else if (absl::StartsWith(command, "heat ") || absl::StartsWith(command, "cool ") ||
             absl::StartsWith(command, "clean ")) {
    transformed_ = true;
  } else if (absl::StartsWith(command, "use ")) {
    lamp_used_ = absl::StrContains(feedback, "turn on");
  }
}

bool Expert::IsTarget(const std::string& entity) const { return TypeWord(entity) == goal_.object; }

std::string Expert::GoOrAct(int place, const std::string& action_here) const {
  if (location_ == place) return action_here;
  return absl::StrCat("go to ", places_[place].name);
}

std::string Expert::Explore(bool for_lamp) const {
  const Catalog& cat = Catalog::Get();
  if (location_ >= 0 && !places_[location_].observed && places_[location_].openable &&
      !places_[location_].open) {
    return absl::StrCat("open ", places_[location_].name);
  }
  const int obj_type = cat.FindObject(goal_.object);
  const LampType lamp = goal_.destination == "floorlamp" ? LampType::kFloorLamp : LampType::kDeskLamp;
  int best = -1;
  double best_score = -1;
  for (size_t i = 0; i < places_.size(); ++i) {
    const Place& p = places_[i];
    if (p.observed || static_cast<int>(i) == location_) continue;
    double prior = for_lamp ? cat.LampPrior(lamp, p.type)
                            : (obj_type >= 0 ? cat.PlacementPrior(obj_type, p.type) : 1.0);
    // Opening costs a step; a small floor keeps every unseen place eventually on the list.
    const double score = (prior + 0.01) / (p.openable ? 2.0 : 1.0);
    if (score > best_score) {
      best_score = score;
      best = static_cast<int>(i);
    }
  }
  if (best < 0) return "look";  // everything seen; nothing sensible left
  return absl::StrCat("go to ", places_[best].name);
}

std::string Expert::Acquire() const {
  const int exclude = goal_.type == TaskType::kPickTwo ? chosen_destination_ : -1;
  // Where it stands first, else the first place listed; there the lowest-numbered instance. The
  // tie-breaks use only what the agent can see (names, numbers), never the game's internal order,
  // so a policy reading the same observations can imitate them.
  int best = -1;
  std::string what;
  for (size_t i = 0; i < places_.size(); ++i) {
    if (static_cast<int>(i) == exclude) continue;
    for (const std::string& e : places_[i].contents) {
      if (!IsTarget(e)) continue;
      const bool same_place = static_cast<int>(i) == best;
      const bool better = best < 0 || (static_cast<int>(i) == location_ && best != location_) ||
                          (same_place && InstanceNumber(e) < InstanceNumber(what));
      if (better) {
        best = static_cast<int>(i);
        what = e;
      }
    }
  }
  if (best >= 0) return GoOrAct(best, absl::StrCat("take ", what, " from ", places_[best].name));
  return Explore(/*for_lamp=*/false);
}

int Expert::TargetPlace() const {
  if (chosen_destination_ >= 0) return chosen_destination_;
  const int dest_type = Catalog::Get().FindReceptacle(goal_.destination);
  int best = -1;
  for (size_t i = 0; i < places_.size(); ++i) {
    if (places_[i].type != dest_type) continue;
    // Prefer where we stand, then one already open, then the first.
    const bool better = best < 0 || static_cast<int>(i) == location_ ||
                        (places_[i].open && !places_[best].open && best != location_);
    if (better) best = static_cast<int>(i);
  }
  return best;
}

int Expert::AppliancePlace() const {
  const Catalog& cat = Catalog::Get();
  std::vector<int> types;
  if (goal_.type == TaskType::kHeat) types = {cat.heat_receptacle()};
  if (goal_.type == TaskType::kCool) types = {cat.cool_receptacle()};
  if (goal_.type == TaskType::kClean) types = cat.clean_receptacles();
  for (int t : types) {
    for (size_t i = 0; i < places_.size(); ++i) {
      if (places_[i].type == t) return static_cast<int>(i);
    }
  }
  return -1;
}

std::string Expert::NextAction() const {
  if (goal_.type == TaskType::kLookInLight) {
    if (holding_.empty()) return Acquire();
    for (size_t i = 0; i < places_.size(); ++i) {
      for (const std::string& e : places_[i].contents) {
        if (TypeWord(e) == goal_.destination) {
          return GoOrAct(static_cast<int>(i), absl::StrCat("use ", e));
        }
      }
    }
    return Explore(/*for_lamp=*/true);
  }
  if (holding_.empty()) return Acquire();
  const bool needs_transform = goal_.type == TaskType::kClean || goal_.type == TaskType::kHeat ||
                               goal_.type == TaskType::kCool;
  if (needs_transform && !transformed_) {
    const int appliance = AppliancePlace();
    if (appliance >= 0) {
      const char* verb = goal_.type == TaskType::kClean ? "clean " : goal_.type == TaskType::kHeat ? "heat " : "cool ";
      return GoOrAct(appliance, absl::StrCat(verb, holding_, " with ", places_[appliance].name));
    }
  }
  const int dest = TargetPlace();
  if (dest < 0) return "look";
  const Place& p = places_[dest];
  if (location_ == dest && p.openable && !p.open) return absl::StrCat("open ", p.name);
  const std::string put = version_ == DataVersion::k2_1_1
                              ? absl::StrCat("put ", holding_, " in/on ", p.name)
                              : absl::StrCat("move ", holding_, " to ", p.name);
  return GoOrAct(dest, put);
}

}  // namespace viper::env
