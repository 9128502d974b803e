#include "env/alfred/alfred_game.h"

#include <algorithm>
#include <numeric>

#include "absl/algorithm/container.h"
#include "absl/strings/ascii.h"
#include "absl/strings/str_cat.h"

namespace viper::env::alfred {
namespace {

constexpr char kNothingHappens[] = "Nothing happens.";
// The help action's feedback as ALFWorld's patch script writes it (TextWorld drops the leading
// newline).
constexpr char kHelpText[] =
    "Available commands:\n"
    "  look:                             look around your current location\n"
    "  inventory:                        check your current inventory\n"
    "  go to (receptacle):               move to a receptacle\n"
    "  open (receptacle):                open a receptacle\n"
    "  close (receptacle):               close a receptacle\n"
    "  take (object) from (receptacle):  take an object from a receptacle\n"
    "  move (object) to (receptacle):  place an object in or on a receptacle\n"
    "  examine (something):              examine a receptacle or an object\n"
    "  use (object):                     use an object\n"
    "  heat (object) with (receptacle):  heat an object using a receptacle\n"
    "  clean (object) with (receptacle): clean an object using a receptacle\n"
    "  cool (object) with (receptacle):  cool an object using a receptacle\n"
    "  slice (object) with (object):     slice an object using a sharp object\n";

int FindEntity(const Problem& p, Kind k, absl::string_view id) {
  const std::vector<Entity>& list = p.of(k);
  for (int i = 0; i < static_cast<int>(list.size()); ++i) {
    if (list[i].id == id) return i;
  }
  return -1;
}

void MarkType(const Problem& p, Kind k, absl::string_view id, std::vector<uint8_t>* flags) {
  const int i = FindEntity(p, k, id);
  if (i >= 0) (*flags)[i] = 1;
}

}  // namespace

std::string DisplayList(const std::vector<std::string>& items) {
  if (items.empty()) return "nothing";
  std::string out = items[0];
  for (size_t i = 1; i < items.size(); ++i) {
    absl::StrAppend(&out, i + 1 == items.size() ? ", and " : ", ", items[i]);
  }
  return out;
}

AlfredGame::AlfredGame(Problem problem) : AlfredGame(std::move(problem), GrammarVersion::k2_1_1) {}

AlfredGame::AlfredGame(Problem problem, GrammarVersion play_as) : problem_(std::move(problem)) {
  version_ = problem_.grammar == GrammarVersion::k2_1_2 ? GrammarVersion::k2_1_2 : play_as;
  LoadStatics();
  goal_binding_.assign(problem_.goal_variables, -1);
  PlanQuantifiers(problem_.goal);
  NoteGoalPredicates(problem_.goal);
  ApplyInit();
  initial_state_ = state_;
  PrepareGotos();
}

void AlfredGame::NoteGoalPredicates(const Formula& f) {
  if (f.op == Formula::Op::kAtom) goal_predicates_ |= uint64_t{1} << static_cast<int>(f.pred);
  for (const Formula& c : f.children) NoteGoalPredicates(c);
}

void AlfredGame::PrepareGotos() {
  for (int r = 0; r < NumReceptacles(); ++r) {
    for (int loc = 0; loc < NumLocations(); ++loc) {
      if (absl::c_linear_search(receptacles_at_[loc], r)) {
        gotos_.emplace_back(absl::StrCat("go to ", Name(Kind::kReceptacle, r)),
                            GroundAction{ActionKind::kGoto, -1, static_cast<int16_t>(r),
                                         static_cast<int16_t>(loc)});
      }
    }
  }
  std::stable_sort(gotos_.begin(), gotos_.end(),
                   [](const auto& a, const auto& b) { return a.first < b.first; });
}

void AlfredGame::LoadStatics() {
  const int objects = NumObjects(), receptacles = NumReceptacles();
  const int rtypes = problem_.count(Kind::kRType), otypes = problem_.count(Kind::kOType);
  receptacle_location_.assign(receptacles, -1);
  receptacles_at_.assign(NumLocations(), {});
  openable_.assign(receptacles, 0);
  receptacle_type_.assign(receptacles, -1);
  object_type_.assign(objects, -1);
  can_contain_.assign(static_cast<size_t>(rtypes) * otypes, 0);
  for (auto* v : {&pickupable_, &cleanable_, &heatable_, &coolable_, &toggleable_, &sliceable_,
                  &receptacle_object_}) {
    v->assign(objects, 0);
  }
  in_receptacle_object_.assign(static_cast<size_t>(objects) * objects, 0);
  for (const auto& [pred, a] : problem_.init) {
    switch (pred) {
      case Pred::kReceptacleAtLocation:
        if (receptacle_location_[a[0]] < 0) receptacle_location_[a[0]] = a[1];
        receptacles_at_[a[1]].push_back(a[0]);
        break;
      case Pred::kOpenable:
        openable_[a[0]] = 1;
        break;
      case Pred::kReceptacleType:
        receptacle_type_[a[0]] = a[1];
        break;
      case Pred::kObjectType:
        object_type_[a[0]] = a[1];
        break;
      case Pred::kCanContain:
        can_contain_[a[0] * otypes + a[1]] = 1;
        break;
      case Pred::kPickupable:
        pickupable_[a[0]] = 1;
        break;
      case Pred::kCleanable:
        cleanable_[a[0]] = 1;
        break;
      case Pred::kHeatable:
        heatable_[a[0]] = 1;
        break;
      case Pred::kCoolable:
        coolable_[a[0]] = 1;
        break;
      case Pred::kToggleable:
        toggleable_[a[0]] = 1;
        break;
      case Pred::kSliceable:
        sliceable_[a[0]] = 1;
        break;
      case Pred::kIsReceptacleObject:
        receptacle_object_[a[0]] = 1;
        break;
      case Pred::kInReceptacleObject:
        in_receptacle_object_[a[0] * objects + a[1]] = 1;
        break;
      default:
        break;  // dynamic facts: ApplyInit
    }
  }
  for (std::vector<int>& at : receptacles_at_) std::sort(at.begin(), at.end());
  clean_type_.assign(rtypes, 0);
  heat_type_.assign(rtypes, 0);
  cool_type_.assign(rtypes, 0);
  knife_type_.assign(otypes, 0);
  MarkType(problem_, Kind::kRType, "sinktype", &clean_type_);
  MarkType(problem_, Kind::kRType, "sinkbasintype", &clean_type_);
  MarkType(problem_, Kind::kRType, "microwavetype", &heat_type_);
  MarkType(problem_, Kind::kRType, "fridgetype", &cool_type_);
  MarkType(problem_, Kind::kOType, "knifetype", &knife_type_);
  MarkType(problem_, Kind::kOType, "butterknifetype", &knife_type_);
}

void AlfredGame::ApplyInit() {
  const int objects = NumObjects(), receptacles = NumReceptacles(), locations = NumLocations();
  state_ = AlfredState();
  state_.opened.assign(receptacles, 0);
  state_.in_receptacle.assign(static_cast<size_t>(objects) * receptacles, 0);
  state_.not_in_receptacle.assign(static_cast<size_t>(objects) * receptacles, 0);
  state_.object_at_location.assign(static_cast<size_t>(objects) * locations, 0);
  for (auto* v : {&state_.held, &state_.clean, &state_.hot, &state_.cool, &state_.sliced,
                  &state_.toggled, &state_.on}) {
    v->assign(objects, 0);
  }
  for (const auto& [pred, a] : problem_.init) {
    switch (pred) {
      case Pred::kAtLocation:
        state_.agent_location = a[1];
        break;
      case Pred::kOpened:
        state_.opened[a[0]] = 1;
        break;
      case Pred::kInReceptacle:
        state_.in_receptacle[a[0] * receptacles + a[1]] = 1;
        break;
      case Pred::kObjectAtLocation:
        state_.object_at_location[a[0] * locations + a[1]] = 1;
        break;
      case Pred::kHolds:
        state_.held[a[1]] = 1;
        break;
      case Pred::kHoldsAny:
        state_.holds_any = true;
        break;
      case Pred::kIsClean:
        state_.clean[a[0]] = 1;
        break;
      case Pred::kIsHot:
        state_.hot[a[0]] = 1;
        break;
      case Pred::kIsCool:
        state_.cool[a[0]] = 1;
        break;
      case Pred::kIsSliced:
        state_.sliced[a[0]] = 1;
        break;
      case Pred::kIsToggled:
        state_.toggled[a[0]] = 1;
        break;
      case Pred::kIsOn:
        state_.on[a[0]] = 1;
        break;
      default:
        break;
    }
  }
}

bool AlfredGame::StaticFact(Pred pred, int a, int b) const {
  switch (pred) {
    case Pred::kPickupable:
      return pickupable_[a];
    case Pred::kCleanable:
      return cleanable_[a];
    case Pred::kHeatable:
      return heatable_[a];
    case Pred::kCoolable:
      return coolable_[a];
    case Pred::kToggleable:
      return toggleable_[a];
    case Pred::kSliceable:
      return sliceable_[a];
    case Pred::kIsReceptacleObject:
      return receptacle_object_[a];
    case Pred::kInReceptacleObject:
      return in_receptacle_object_[a * NumObjects() + b];
    case Pred::kCanContain:
      return can_contain_[a * problem_.count(Kind::kOType) + b];
    default:
      return false;
  }
}

bool AlfredGame::Reachable(int r) const {
  return receptacle_location_[r] == state_.agent_location && (!openable_[r] || state_.opened[r]);
}

// ---- texts (the 2.1.1 grammar's rules) ---------------------------------------------------------

std::string AlfredGame::ReceptacleText(int r) const {
  const std::string& name = Name(Kind::kReceptacle, r);
  if (openable_[r] && !state_.opened[r]) return absl::StrCat("The ", name, " is closed.");
  std::vector<std::string> items;
  for (int o = 0; o < NumObjects(); ++o) {
    if (in_receptacle(o, r)) items.push_back(absl::StrCat("a ", Name(Kind::kObject, o)));
  }
  if (openable_[r])
    return absl::StrCat("The ", name, " is open. In it, you see ", DisplayList(items), ".");
  return absl::StrCat("On the ", name, ", you see ", DisplayList(items), ".");
}

std::string AlfredGame::LookText() const {
  const std::vector<int>& here = receptacles_at_[state_.agent_location];
  if (here.empty())
    return "You are in the middle of a room. Looking quickly around you, you see nothing.";
  std::vector<std::string> names;
  for (int r : here) names.push_back(Name(Kind::kReceptacle, r));
  // list_objects_on_the_floor: one entry per (o, r) with o at this location, r here and
  // not_inreceptacle(o, r) in the state (o was taken out of r and not put back), o-major.
  std::vector<std::string> floor;
  for (int o = 0; o < NumObjects(); ++o) {
    if (!AtLocation(o, state_.agent_location)) continue;
    for (int r : here) {
      if (state_.not_in_receptacle[o * NumReceptacles() + r]) {
        floor.push_back(absl::StrCat("a ", Name(Kind::kObject, o)));
      }
    }
  }
  return absl::StrCat("You are facing the ", DisplayList(names), ". Next to it, you see ",
                      DisplayList(floor), ".");
}

std::string AlfredGame::InventoryText() const {
  if (!state_.holds_any) return "You are not carrying anything.";
  std::vector<std::string> items;
  for (int o = 0; o < NumObjects(); ++o) {
    if (state_.held[o]) items.push_back(absl::StrCat("a ", Name(Kind::kObject, o)));
  }
  return absl::StrCat("You are carrying: ", DisplayList(items), ".");
}

std::string AlfredGame::ObjectText(int o) const {
  const std::string& n = Name(Kind::kObject, o);
  if (receptacle_object_[o]) {
    std::vector<std::string> items;
    for (int inner = 0; inner < NumObjects(); ++inner) {
      if (inner != o && in_receptacle_object_[inner * NumObjects() + o]) {
        items.push_back(absl::StrCat("a ", Name(Kind::kObject, inner)));
      }
    }
    return absl::StrCat("This is a normal ", n, ". In it, you see ", DisplayList(items), ".");
  }
  const bool clean = state_.clean[o], hot = state_.hot[o], cool = state_.cool[o],
             sliced = state_.sliced[o];
  if (clean && hot && sliced) return absl::StrCat("This is a hot and clean sliced ", n, ".");
  if (clean && cool && sliced) return absl::StrCat("This is a cool and clean sliced ", n, ".");
  if (clean && sliced) return absl::StrCat("This is a clean sliced ", n, ".");
  if (hot && sliced) return absl::StrCat("This is a hot sliced ", n, ".");
  if (cool && sliced) return absl::StrCat("This is a cool sliced ", n, ".");
  if (clean && hot) return absl::StrCat("This is a hot and clean ", n, ".");
  if (clean && cool) return absl::StrCat("This is a cool and clean ", n, ".");
  if (hot) return absl::StrCat("This is a hot ", n, ".");
  if (clean) return absl::StrCat("This is a clean ", n, ".");
  if (cool) return absl::StrCat("This is a cold ", n, ".");
  if (toggleable_[o] && state_.toggled[o]) return absl::StrCat("This ", n, " is on.");
  // "This {o} is off." needs `not_istoggled` facts, which no state holds.
  if (sliceable_[o] && sliced) return absl::StrCat("This is a sliced ", n, ".");
  return absl::StrCat("There's nothing special about ", n, ".");
}

// ---- episode ------------------------------------------------------------------------------------

const std::string& AlfredGame::Reset() {
  state_ = initial_state_;
  facing_ = state_.agent_location >= 0 && !receptacles_at_[state_.agent_location].empty()
                ? receptacles_at_[state_.agent_location][0]
                : -1;
  admissible_valid_ = false;
  last_admissible_ = false;
  won_ = CheckGoal();
  if (!intro_.empty()) {
    observation_ = intro_;
    return observation_;
  }
  std::string look;
  if (state_.agent_location >= 0 && !receptacles_at_[state_.agent_location].empty()) {
    look = LookText();
  } else {
    // The intro derives #look.feedback# with no location bound: list_appliances then lists every
    // receptacleatlocation fact, in (receptacle id, location id) order.
    std::vector<std::string> all;
    for (int r = 0; r < NumReceptacles(); ++r) {
      for (int l = 0; l < NumLocations(); ++l) {
        if (absl::c_linear_search(receptacles_at_[l], r))
          all.push_back(absl::StrCat("a ", Name(Kind::kReceptacle, r)));
      }
    }
    look = absl::StrCat("You are in the middle of a room. Looking quickly around you, you see ",
                        DisplayList(all), ".");
  }
  intro_ = absl::StrCat("-= Welcome to TextWorld, ALFRED! =-\n\n", look, "\n\n", problem_.task);
  observation_ = intro_;
  return observation_;
}

void AlfredGame::AddAction(const GroundAction& a, std::string command) {
  scratch_.emplace_back(std::move(command), a);
}

void AlfredGame::BuildAdmissible() {
  scratch_.clear();
  const int l = state_.agent_location;
  const std::vector<int> none;
  const std::vector<int>& here = l >= 0 ? receptacles_at_[l] : none;
  auto rname = [&](int r) -> const std::string& { return Name(Kind::kReceptacle, r); };
  auto oname = [&](int o) -> const std::string& { return Name(Kind::kObject, o); };
  if (l >= 0) AddAction({ActionKind::kLook}, "look");
  AddAction({ActionKind::kInventory}, "inventory");
  if (version_ == GrammarVersion::k2_1_2) AddAction({ActionKind::kHelp}, "help");
  for (int r : here) {
    const int16_t r16 = static_cast<int16_t>(r);
    AddAction({ActionKind::kExamineReceptacle, -1, r16}, absl::StrCat("examine ", rname(r)));
    if (openable_[r]) {
      if (state_.opened[r]) {
        AddAction({ActionKind::kClose, -1, r16}, absl::StrCat("close ", rname(r)));
      } else {
        AddAction({ActionKind::kOpen, -1, r16}, absl::StrCat("open ", rname(r)));
      }
    }
    const bool reachable = !openable_[r] || state_.opened[r];
    for (int o = 0; o < NumObjects(); ++o) {
      const int16_t o16 = static_cast<int16_t>(o);
      if (in_receptacle(o, r)) {
        if (toggleable_[o])
          AddAction({ActionKind::kToggle, o16, r16}, absl::StrCat("use ", oname(o)));
        // examineObject's first disjunct (an object in a reachable receptacle) never grounds:
        // the real engine offers "examine O" for held objects only.
        if (reachable && pickupable_[o] && !state_.holds_any) {
          AddAction({ActionKind::kPickup, o16, r16},
                    absl::StrCat("take ", oname(o), " from ", rname(r)));
        }
      }
      if (!state_.held[o]) continue;
      const int rt = receptacle_type_[r], ot = object_type_[o];
      if (reachable && rt >= 0 && ot >= 0 && can_contain_[rt * problem_.count(Kind::kOType) + ot]) {
        AddAction({ActionKind::kPut, o16, r16},
                  version_ == GrammarVersion::k2_1_2
                      ? absl::StrCat("move ", oname(o), " to ", rname(r))
                      : absl::StrCat("put ", oname(o), " in/on ", rname(r)));
      }
      if (rt >= 0 && cleanable_[o] && clean_type_[rt]) {
        AddAction({ActionKind::kClean, o16, r16},
                  absl::StrCat("clean ", oname(o), " with ", rname(r)));
      }
      if (rt >= 0 && heatable_[o] && heat_type_[rt]) {
        AddAction({ActionKind::kHeat, o16, r16},
                  absl::StrCat("heat ", oname(o), " with ", rname(r)));
      }
      if (rt >= 0 && coolable_[o] && cool_type_[rt]) {
        AddAction({ActionKind::kCool, o16, r16},
                  absl::StrCat("cool ", oname(o), " with ", rname(r)));
      }
    }
  }
  for (int o = 0; o < NumObjects(); ++o) {
    if (!state_.held[o]) continue;
    AddAction({ActionKind::kExamineObject, static_cast<int16_t>(o)},
              absl::StrCat("examine ", oname(o)));
    const int kt = object_type_[o];
    if (l < 0 || kt < 0 || !knife_type_[kt]) continue;
    for (int co = 0; co < NumObjects(); ++co) {
      if (sliceable_[co] && AtLocation(co, l)) {
        AddAction({ActionKind::kSlice, static_cast<int16_t>(co), -1, -1, static_cast<int16_t>(o)},
                  absl::StrCat("slice ", oname(co), " with ", oname(o)));
      }
    }
  }
  // TextWorld: sorted(set(commands)); of actions with one command the first found is executed.
  std::stable_sort(scratch_.begin(), scratch_.end(),
                   [](const auto& a, const auto& b) { return a.first < b.first; });
  // Merged with the prepared gotos; fast-downward never grounds GotoLocation with lStart == lEnd.
  size_t count = 0;
  auto emit = [&](const std::string& command, const GroundAction& action) {
    if (count > 0 && admissible_[count - 1] == command) return;
    if (count == admissible_.size()) {
      admissible_.push_back(command);
      admissible_actions_.push_back(action);
    } else {
      admissible_[count].assign(command);  // reuses the string's buffer
      admissible_actions_[count] = action;
    }
    ++count;
  };
  size_t d = 0;
  for (const auto& [command, action] : gotos_) {
    if (l < 0 || action.location == l) continue;
    while (d < scratch_.size() && scratch_[d].first < command) {
      emit(scratch_[d].first, scratch_[d].second);
      ++d;
    }
    emit(command, action);
  }
  for (; d < scratch_.size(); ++d) emit(scratch_[d].first, scratch_[d].second);
  admissible_.resize(count);
  admissible_actions_.resize(count);
  admissible_valid_ = true;
}

const std::vector<std::string>& AlfredGame::AdmissibleCommands() {
  if (!admissible_valid_) BuildAdmissible();
  return admissible_;
}

std::string AlfredGame::Execute(const GroundAction& a) {
  const int o = a.object, r = a.receptacle, l = state_.agent_location;
  const std::string& on = o >= 0 ? Name(Kind::kObject, o) : problem_.task;
  const std::string& rn = r >= 0 ? Name(Kind::kReceptacle, r) : problem_.task;
  switch (a.kind) {
    case ActionKind::kHelp:
      return kHelpText;
    case ActionKind::kLook:
      return LookText();
    case ActionKind::kInventory:
      return InventoryText();
    case ActionKind::kExamineReceptacle:
      return ReceptacleText(r);
    case ActionKind::kExamineObject:
      return ObjectText(o);
    case ActionKind::kGoto:
      state_.agent_location = a.location;
      facing_ = r;
      // 2.1.1 names the location ("loc 12"), 2.1.2+ the receptacle.
      return absl::StrCat(
          "You arrive at ",
          version_ == GrammarVersion::k2_1_2 ? rn : Name(Kind::kLocation, a.location), ". ",
          ReceptacleText(r));
    case ActionKind::kOpen:
      state_.opened[r] = 1;
      return absl::StrCat("You open the ", rn, ". ", ReceptacleText(r));
    case ActionKind::kClose:
      state_.opened[r] = 0;
      return absl::StrCat("You close the ", rn, ".");
    case ActionKind::kPickup:
      state_.in_receptacle[o * NumReceptacles() + r] = 0;
      state_.not_in_receptacle[o * NumReceptacles() + r] = 1;
      state_.held[o] = 1;
      state_.holds_any = true;
      state_.object_at_location[o * NumLocations() + l] = 0;
      return absl::StrCat("You pick up the ", on, " from the ", rn, ".");
    case ActionKind::kPut:
      state_.in_receptacle[o * NumReceptacles() + r] = 1;
      state_.not_in_receptacle[o * NumReceptacles() + r] = 0;
      state_.object_at_location[o * NumLocations() + l] = 1;
      state_.held[o] = 0;
      state_.holds_any = false;
      return version_ == GrammarVersion::k2_1_2
                 ? absl::StrCat("You move the ", on, " to the ", rn, ".")
                 : absl::StrCat("You put the ", on, " in/on the ", rn, ".");
    case ActionKind::kClean:
      state_.clean[o] = 1;
      return absl::StrCat("You clean the ", on, " using the ", rn, ".");
    case ActionKind::kHeat:
      state_.hot[o] = 1;
      state_.cool[o] = 0;
      return absl::StrCat("You heat the ", on, " using the ", rn, ".");
    case ActionKind::kCool:
      state_.cool[o] = 1;
      state_.hot[o] = 0;
      return absl::StrCat("You cool the ", on, " using the ", rn, ".");
    case ActionKind::kToggle:
      state_.on[o] = !state_.on[o];
      state_.toggled[o] = 1;
      return absl::StrCat("You turn on the ", on, ".");
    case ActionKind::kSlice:
      state_.sliced[o] = 1;
      return absl::StrCat("You sliced the ", on, " with the ", Name(Kind::kObject, a.tool), ".");
  }
  return kNothingHappens;
}

const std::string& AlfredGame::Step(absl::string_view command) {
  if (!admissible_valid_) BuildAdmissible();
  const absl::string_view stripped = absl::StripAsciiWhitespace(command);
  const auto it = std::lower_bound(admissible_.begin(), admissible_.end(), stripped,
                                   [](const std::string& a, absl::string_view b) { return a < b; });
  last_admissible_ = it != admissible_.end() && *it == stripped;
  if (!last_admissible_) {
    observation_ = kNothingHappens;
    return observation_;
  }
  const GroundAction action = admissible_actions_[it - admissible_.begin()];
  observation_ = Execute(action);
  admissible_valid_ = false;
  auto bit = [](Pred p) { return uint64_t{1} << static_cast<int>(p); };
  uint64_t changed = 0;
  switch (action.kind) {
    case ActionKind::kHelp:
    case ActionKind::kLook:
    case ActionKind::kInventory:
    case ActionKind::kExamineReceptacle:
    case ActionKind::kExamineObject:
      break;
    case ActionKind::kGoto:
      changed = bit(Pred::kAtLocation);
      break;
    case ActionKind::kOpen:
    case ActionKind::kClose:
      changed = bit(Pred::kOpened);
      break;
    case ActionKind::kPickup:
    case ActionKind::kPut:
      changed = bit(Pred::kInReceptacle) | bit(Pred::kHolds) | bit(Pred::kHoldsAny) |
                bit(Pred::kObjectAtLocation);
      break;
    case ActionKind::kClean:
      changed = bit(Pred::kIsClean);
      break;
    case ActionKind::kHeat:
    case ActionKind::kCool:
      changed = bit(Pred::kIsHot) | bit(Pred::kIsCool);
      break;
    case ActionKind::kToggle:
      changed = bit(Pred::kIsOn) | bit(Pred::kIsToggled);
      break;
    case ActionKind::kSlice:
      changed = bit(Pred::kIsSliced);
      break;
  }
  if (changed & goal_predicates_) won_ = CheckGoal();
  return observation_;
}

}  // namespace viper::env::alfred
