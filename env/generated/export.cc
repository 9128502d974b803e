#include "env/generated/export.h"

#include <filesystem>
#include <fstream>
#include <sstream>
#include <system_error>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_replace.h"
#include "env/alfred/game_library.h"
#include "env/alfred/problem.h"
#include "env/generated/alfred_problem.h"
#include "nlohmann/json.hpp"

namespace viper::env {
namespace {

namespace fs = std::filesystem;

struct Template {
  std::string domain;
  std::string grammar;  // with its task rule's sentence
  std::string task;     // that sentence
};

absl::StatusOr<std::string> ReadFile(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return absl::NotFoundError(absl::StrCat("cannot open ", path));
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

// A real game file: `like` itself, or the first game of a split of the data folder `like`.
absl::StatusOr<std::string> TemplatePath(const std::string& like) {
  if (fs::is_regular_file(like)) return like;
  absl::StatusOr<std::shared_ptr<alfred::GameLibrary>> library = alfred::GameLibrary::Open(like);
  if (!library.ok()) return library.status();
  for (const char* split : {"valid_seen", "valid_unseen", "train"}) {
    auto games = (*library)->List(split);
    if (games.ok() && !(*games)->empty()) return (**games)[0].path;
  }
  return absl::NotFoundError(absl::StrCat(like, " holds no playable ALFWorld game to take the domain and grammar from"));
}

absl::StatusOr<Template> LoadTemplate(const std::string& like) {
  absl::StatusOr<std::string> path = TemplatePath(like);
  if (!path.ok()) return path.status();
  absl::StatusOr<alfred::Problem> problem = alfred::LoadTwPddl(*path);
  if (!problem.ok()) return problem.status();
  if (problem->grammar != alfred::GrammarVersion::k2_1_1) {
    return absl::InvalidArgumentError(absl::StrCat(
        *path, " is a 2.1.2+ file; export takes ALFWorld's 2.1.1 files as its template"));
  }
  absl::StatusOr<std::string> text = ReadFile(*path);
  if (!text.ok()) return text.status();
  const nlohmann::json game = nlohmann::json::parse(*text);  // LoadTwPddl has checked it
  return Template{game["pddl_domain"].get<std::string>(), game["grammar"].get<std::string>(),
                  problem->task};
}

absl::StatusOr<std::string> GrammarWithTask(const Template& t, const std::string& task) {
  const std::string old_rule = absl::StrCat("\"rhs\": \"", t.task, "\"");
  const size_t at = t.grammar.find(old_rule);
  if (at == std::string::npos || t.grammar.find(old_rule, at + 1) != std::string::npos) {
    return absl::InvalidArgumentError("the template grammar's task rule is not found exactly once");
  }
  std::string grammar = t.grammar;
  grammar.replace(at, old_rule.size(), absl::StrCat("\"rhs\": \"", task, "\""));
  return grammar;
}

// Writes through a temporary file and a rename, so no half-written game is ever left.
absl::Status WriteAtomically(const fs::path& path, const std::string& content) {
  const fs::path tmp = fs::path(path).concat(".tmp");
  {
    std::ofstream out(tmp, std::ios::binary | std::ios::trunc);
    out << content;
    out.flush();
    if (!out) return absl::DataLossError(absl::StrCat("cannot write ", tmp.string()));
  }
  std::error_code ec;
  fs::rename(tmp, path, ec);
  if (ec) return absl::DataLossError(absl::StrCat("cannot rename ", tmp.string(), ": ", ec.message()));
  return absl::OkStatus();
}

absl::Status CheckEmpty(const fs::path& folder) {
  std::error_code ec;
  if (fs::exists(folder, ec) && !fs::is_empty(folder, ec)) {
    return absl::AlreadyExistsError(absl::StrCat(
        folder.string(), " already holds games; export into a data folder without this split"));
  }
  return absl::OkStatus();
}

absl::Status ExportOne(const Game& game, const Template& t, const fs::path& split_folder) {
  absl::StatusOr<AlfredGameText> text = WriteAlfredProblem(game);
  if (!text.ok()) return text.status();
  absl::StatusOr<std::string> grammar = GrammarWithTask(t, text->task_sentence);
  if (!grammar.ok()) return grammar.status();
  const fs::path dir = split_folder / game.name;
  std::error_code ec;
  fs::create_directories(dir, ec);
  if (ec) return absl::PermissionDeniedError(absl::StrCat("cannot create ", dir.string(), ": ", ec.message()));
  const nlohmann::json file = {{"pddl_domain", t.domain},
                               {"grammar", *grammar},
                               {"pddl_problem", text->pddl_problem},
                               {"solvable", true}};
  if (absl::Status s = WriteAtomically(dir / "traj_data.json", text->traj_data.dump(2)); !s.ok())
    return s;
  if (absl::Status s = WriteAtomically(dir / "game.tw-pddl", file.dump()); !s.ok()) return s;
  // Read back by the reader real games go through: what was written is a game it accepts.
  absl::StatusOr<alfred::Problem> back = alfred::LoadTwPddl((dir / "game.tw-pddl").string());
  if (!back.ok()) return back.status();
  if (back->task != text->task_sentence) {
    return absl::InternalError(absl::StrCat(game.name, ": the task sentence did not survive the round trip"));
  }
  return absl::OkStatus();
}

}  // namespace

absl::StatusOr<ExportResult> ExportGames(const ExportRequest& request) {
  if (request.out.empty()) return absl::InvalidArgumentError("no output folder given");
  if (request.like.empty()) {
    return absl::InvalidArgumentError(
        "no ALFWorld data folder or game file given to take the domain and grammar from");
  }
  absl::StatusOr<Template> t = LoadTemplate(request.like);
  if (!t.ok()) return t.status();
  absl::StatusOr<GameSet> set = GameSet::Create(request.split, request.seed);
  if (!set.ok()) return set.status();
  const int count = request.games < 0 ? set->size() : std::min(request.games, set->size());
  const fs::path split_folder =
      fs::path(request.out) / "json_2.1.1" / std::string(SplitName(request.split));
  if (absl::Status s = CheckEmpty(split_folder); !s.ok()) return s;
  for (int i = 0; i < count; ++i) {
    absl::StatusOr<Game> game = set->Generate(i);
    if (!game.ok()) return game.status();
    if (absl::Status s = ExportOne(*game, *t, split_folder); !s.ok()) return s;
  }
  return ExportResult{count, split_folder.string()};
}

}  // namespace viper::env
