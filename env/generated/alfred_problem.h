// A game of the built-in generator written the way ALFWorld writes its games: an alfred.pddl
// problem whose entities carry THOR-style ids ("Mug_bar__plus_03_dot_41_bar_..."), the initial
// facts, the goal formula of ALFWorld's goal library, the grammar's task sentence, and
// traj_data.json's task parameters (which ALFWorld's handcoded expert reads).
//
// Ids are drawn from the game's seed. Their order decides ALFWorld's instance numbers (the
// alphabetically first id of a name gets the highest number) and the order of every listing, so
// the ids are chosen to give back the generator's own names ("drawer 3"), while the goal object
// is no more likely to come first or to carry any particular number than in ALFWorld's files.
#pragma once

#include <string>

#include "absl/status/statusor.h"
#include "env/alfred/problem.h"
#include "env/game.h"
#include "nlohmann/json.hpp"

namespace viper::env {

struct AlfredGameText {
  std::string pddl_problem;   // "(define (problem ...) (:domain alfred) (:objects ...) ...)"
  std::string task_sentence;  // "Your task is to: put a clean mug in coffeemachine."
  nlohmann::json traj_data;   // {"task_type", "pddl_params": {...}, "scene", "task_id"}
};

absl::StatusOr<AlfredGameText> WriteAlfredProblem(const Game& game);

// The game read back through the reader real games go through (alfred::ParsePddlProblem). An
// internal error if ALFWorld's naming of an entity differs from the generator's name for it.
absl::StatusOr<alfred::Problem> ToAlfredProblem(const Game& game, alfred::GrammarVersion grammar);

}  // namespace viper::env
