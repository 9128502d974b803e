// Frames of real ALFWorld games. THOR's images are not available, so the project's renderer
// draws the state the built-in engine holds for a real game: its receptacles, objects and lamps
// are mapped onto the catalog's types (by ALFWorld type name) as a Game and FloorPlan of the
// household environment, and each state (where the agent is, what is open, held, hot, cold,
// clean, which lamps are on) is shown through HouseholdEnv::ShowState. Entities of types the
// catalog does not draw are left out of the picture (the text still names them). Games of the
// built-in generator keep their own floor plan.
#pragma once

#include <memory>
#include <vector>

#include "env/alfred/alfred_game.h"
#include "env/game.h"
#include "env/household_env.h"

namespace viper::env {

class RealGameView {
 public:
  // `scene_name`: the game's name ("<task>-<Obj>-<Recep>-<scene number>/<trial>"), which gives
  // the room type and the renderer's colours.
  RealGameView(const alfred::Problem& problem, const std::string& scene_name);
  // A game of the built-in generator (env/generated wrote `problem` from it): drawn with its own
  // floor plan, so its frames are the household environment's frames of the same state.
  RealGameView(const alfred::Problem& problem, const Game& generated);

  // Puts `env` in the state of `game` (which must play the problem given at construction).
  void Show(const alfred::AlfredGame& game, HouseholdEnv& env) const;

  const Game& game() const { return game_; }

 private:
  std::unique_ptr<FloorPlan> plan_;  // Game keeps a pointer to it
  Game game_;
  std::vector<int> receptacle_of_;  // real receptacle -> plan receptacle, -1 when not drawn
  std::vector<int> object_of_;      // real object -> game object, -1 when not drawn
  std::vector<int> lamp_of_;        // real object -> plan lamp, -1 when not a lamp
};

}  // namespace viper::env
