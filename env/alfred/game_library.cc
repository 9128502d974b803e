#include "env/alfred/game_library.h"

#include <algorithm>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/strip.h"
#include "nlohmann/json.hpp"

namespace viper::env::alfred {
namespace {

namespace fs = std::filesystem;

constexpr const char* kTaskTypes[] = {
    "pick_and_place_simple",          "look_at_obj_in_light",
    "pick_clean_then_place_in_recep", "pick_heat_then_place_in_recep",
    "pick_cool_then_place_in_recep",  "pick_two_obj_and_place"};

absl::StatusOr<nlohmann::json> ReadJson(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return absl::NotFoundError(absl::StrCat("cannot open ", path.string()));
  std::stringstream ss;
  ss << in.rdbuf();
  nlohmann::json j = nlohmann::json::parse(ss.str(), nullptr, false);
  if (j.is_discarded())
    return absl::InvalidArgumentError(absl::StrCat(path.string(), " is not valid JSON"));
  return j;
}

}  // namespace

std::string SplitFolder(const std::string& root, const std::string& split) {
  std::error_code ec;
  if (split == "train" && !fs::is_directory(fs::path(root) / "train", ec) &&
      fs::is_directory(fs::path(root) / "valid_train", ec)) {
    return "valid_train";
  }
  return split;
}

std::string GoalOf(const std::string& task_sentence) {
  absl::string_view goal = task_sentence;
  const size_t at = goal.rfind("Your task is to: ");
  if (at != absl::string_view::npos) goal = goal.substr(at + 17);
  goal = absl::StripAsciiWhitespace(goal);
  absl::ConsumeSuffix(&goal, ".");
  return std::string(goal);
}

absl::StatusOr<std::shared_ptr<GameLibrary>> GameLibrary::Open(const std::string& data) {
  std::error_code ec;
  if (data.empty()) return absl::InvalidArgumentError("no ALFWorld data folder given");
  if (!fs::is_directory(data, ec)) {
    return absl::NotFoundError(
        absl::StrCat("ALFWorld data folder ", data, " does not exist or is not a folder"));
  }
  fs::path root = fs::path(data) / "json_2.1.1";
  if (!fs::is_directory(root, ec)) {
    if (fs::path(data).filename() != "json_2.1.1") {
      return absl::NotFoundError(
          absl::StrCat("ALFWorld data folder ", data, " has no json_2.1.1/ folder (expected ", data,
                       "/json_2.1.1/<split>/..., as alfworld-download lays it out)"));
    }
    root = data;
  }
  return std::shared_ptr<GameLibrary>(new GameLibrary(root.string()));
}

absl::StatusOr<std::vector<GameFile>> GameLibrary::Scan(const std::string& folder) const {
  const fs::path dir = fs::path(root_) / folder;
  std::vector<GameFile> games;
  std::error_code ec;
  for (auto it = fs::recursive_directory_iterator(dir, ec); !ec && it != fs::end(it);
       it.increment(ec)) {
    const fs::path trial = it->path();
    if (!fs::exists(trial / "traj_data.json") || !fs::exists(trial / "game.tw-pddl")) continue;
    const std::string rel = fs::relative(trial, dir).string();
    if (absl::StrContains(rel, "movable") || absl::StrContains(rel, "Sliced")) continue;
    absl::StatusOr<nlohmann::json> game = ReadJson(trial / "game.tw-pddl");
    // Listed (so Reset says what is wrong with it) unless it parses and is not solvable.
    if (game.ok() && (!game->is_object() || !game->value("solvable", false))) continue;
    absl::StatusOr<nlohmann::json> traj = ReadJson(trial / "traj_data.json");
    if (!traj.ok()) return traj.status();
    const std::string task_type = traj->is_object() ? traj->value("task_type", "") : "";
    if (std::find(std::begin(kTaskTypes), std::end(kTaskTypes), task_type) ==
        std::end(kTaskTypes)) {
      return absl::InvalidArgumentError(
          absl::StrCat((trial / "traj_data.json").string(), " has task_type '", task_type, "'"));
    }
    games.push_back({rel, (trial / "game.tw-pddl").string(), task_type});
  }
  if (ec)
    return absl::DataLossError(absl::StrCat("cannot list ", dir.string(), ": ", ec.message()));
  std::sort(games.begin(), games.end(),
            [](const GameFile& a, const GameFile& b) { return a.name < b.name; });
  return games;
}

absl::StatusOr<std::shared_ptr<const std::vector<GameFile>>> GameLibrary::List(
    const std::string& split) {
  {
    absl::MutexLock lock(&mu_);
    if (auto it = listings_.find(split); it != listings_.end()) return it->second;
  }
  std::error_code ec;
  const std::string folder = SplitFolder(root_, split);
  if (folder.empty() || absl::StrContains(folder, "/") || folder == "." || folder == ".." ||
      !fs::is_directory(fs::path(root_) / folder, ec)) {
    std::vector<std::string> have;
    for (const auto& e : fs::directory_iterator(root_, ec)) {
      if (e.is_directory()) have.push_back(e.path().filename().string());
    }
    std::sort(have.begin(), have.end());
    std::string list;
    for (const std::string& h : have) absl::StrAppend(&list, list.empty() ? "" : ", ", h);
    return absl::InvalidArgumentError(
        absl::StrCat("unknown split '", split, "' in ", root_, " (has: ", list, ")"));
  }
  absl::StatusOr<std::vector<GameFile>> games = Scan(folder);
  if (!games.ok()) return games.status();
  auto shared = std::make_shared<const std::vector<GameFile>>(*std::move(games));
  absl::MutexLock lock(&mu_);
  return listings_.emplace(split, std::move(shared)).first->second;
}

absl::StatusOr<std::shared_ptr<const Problem>> GameLibrary::Load(const GameFile& game) {
  {
    absl::MutexLock lock(&mu_);
    if (auto it = problems_.find(game.path); it != problems_.end()) return it->second;
  }
  absl::StatusOr<Problem> problem = LoadTwPddl(game.path);
  if (!problem.ok()) return problem.status();
  auto shared = std::make_shared<const Problem>(*std::move(problem));
  absl::MutexLock lock(&mu_);
  return problems_.emplace(game.path, std::move(shared)).first->second;
}

}  // namespace viper::env::alfred
