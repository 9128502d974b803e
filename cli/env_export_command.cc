// `viper env export`: writes games of the built-in generator as an ALFWorld data folder, for
// ALFWorld's own engine (and the differential test) to play.
#include <iostream>

#include "absl/strings/str_cat.h"
#include "cli/commands.h"
#include "env/game.h"
#include "env/generated/export.h"

namespace viper::cli {

int EnvExport(const Args& args) {
  ArgParser p("env export",
              "Writes games of the built-in generator in ALFWorld's file format "
              "(<out>/json_2.1.1/<split>/<task-dir>/<trial>/{game.tw-pddl,traj_data.json}), with "
              "the domain and grammar of a real ALFWorld 2.1.1 game.");
  p.AddRequired("split", "train, valid_seen or valid_unseen");
  p.AddRequired("out", "the data folder to write (its split folder must not hold games yet)");
  p.AddRequired("like", "an ALFWorld data folder or one game.tw-pddl: the domain and grammar");
  p.AddInt("games", 0, "the first N games of the split (0 = all)");
  p.AddInt("seed", static_cast<int>(env::kDefaultGenerationSeed), "the generation seed");
  int code = 0;
  if (!ParseOrExit(p, args, &code)) return code;
  absl::StatusOr<env::Split> split = env::ParseSplit(p.GetString("split"));
  if (!split.ok()) return Fail(split.status());
  if (p.GetInt("games") < 0) return Fail(absl::InvalidArgumentError("--games must be >= 0"));
  env::ExportRequest request;
  request.split = *split;
  request.seed = static_cast<uint64_t>(p.GetInt("seed"));
  request.games = p.GetInt("games") == 0 ? -1 : p.GetInt("games");
  request.like = p.GetString("like");
  request.out = p.GetString("out");
  absl::StatusOr<env::ExportResult> result = env::ExportGames(request);
  if (!result.ok()) return Fail(result.status());
  std::cout << "exported " << result->games << " games to " << result->split_folder << "\n";
  return 0;
}

}  // namespace viper::cli
