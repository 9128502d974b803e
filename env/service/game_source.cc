#include "env/service/game_source.h"

#include "absl/strings/str_cat.h"
#include "env/catalog.h"
#include "env/generated/alfred_problem.h"

namespace viper::env {

absl::StatusOr<std::shared_ptr<const std::vector<alfred::GameFile>>> FileGames::List(
    const std::string& split, uint64_t) {
  return library_->List(split);
}

absl::StatusOr<std::shared_ptr<const alfred::Problem>> FileGames::Load(
    const alfred::GameFile& game) {
  return library_->Load(game);
}

absl::StatusOr<std::unique_ptr<RealGameView>> FileGames::View(const alfred::GameFile& game,
                                                              const alfred::Problem& problem) {
  return std::make_unique<RealGameView>(problem, game.name);
}

absl::StatusOr<const GameSet*> GeneratedGames::SetOf(Split split, uint64_t seed) {
  absl::MutexLock lock(&mu_);
  std::unique_ptr<GameSet>& set = sets_[{static_cast<int>(split), seed}];
  if (set == nullptr) {
    absl::StatusOr<GameSet> created = GameSet::Create(split, seed);
    if (!created.ok()) return created.status();
    set = std::make_unique<GameSet>(*std::move(created));
  }
  return set.get();
}

absl::StatusOr<std::shared_ptr<const std::vector<alfred::GameFile>>> GeneratedGames::List(
    const std::string& split_name, uint64_t seed) {
  absl::StatusOr<Split> split = ParseSplit(split_name);
  if (!split.ok()) return split.status();
  {
    absl::MutexLock lock(&mu_);
    const auto it = listings_.find({static_cast<int>(*split), seed});
    if (it != listings_.end()) return it->second;
  }
  absl::StatusOr<const GameSet*> set = SetOf(*split, seed);
  if (!set.ok()) return set.status();
  auto games = std::make_shared<std::vector<alfred::GameFile>>();
  games->reserve((*set)->size());
  for (int i = 0; i < (*set)->size(); ++i) {
    alfred::GameFile g;
    absl::StatusOr<Game> game = (*set)->Generate(i);
    if (!game.ok()) return game.status();
    g.name = game->name;
    g.path = absl::StrCat("generated:", seed, "/", split_name, "/", i);
    g.task_type = std::string(TaskTypeName(game->task.type));
    g.index = i;
    g.seed = seed;
    g.split = split_name;
    games->push_back(std::move(g));
  }
  absl::MutexLock lock(&mu_);
  auto& listing = listings_[{static_cast<int>(*split), seed}];
  if (listing == nullptr) listing = std::move(games);
  return listing;
}

absl::StatusOr<Game> GeneratedGames::Generate(const alfred::GameFile& game) {
  absl::StatusOr<Split> split = ParseSplit(game.split);
  if (!split.ok()) return split.status();
  absl::StatusOr<const GameSet*> set = SetOf(*split, game.seed);
  if (!set.ok()) return set.status();
  return (*set)->Generate(game.index);
}

absl::StatusOr<std::shared_ptr<const alfred::Problem>> GeneratedGames::Load(
    const alfred::GameFile& game) {
  absl::StatusOr<Game> generated = Generate(game);
  if (!generated.ok()) return generated.status();
  absl::StatusOr<alfred::Problem> problem =
      ToAlfredProblem(*generated, alfred::GrammarVersion::k2_1_1);
  if (!problem.ok()) return problem.status();
  return std::make_shared<const alfred::Problem>(*std::move(problem));
}

absl::StatusOr<std::unique_ptr<RealGameView>> GeneratedGames::View(
    const alfred::GameFile& game, const alfred::Problem& problem) {
  absl::StatusOr<Game> generated = Generate(game);
  if (!generated.ok()) return generated.status();
  return std::make_unique<RealGameView>(problem, *generated);
}

}  // namespace viper::env
