"""One ALFWorld game played by ALFWorld's own text engine (TextWorld's PDDL env + fast-downward),
with ALFWorld's demangled names and its handcoded expert, as alfworld.agents.environment plays it.

fast-downward runs in-process and is not thread-safe (its PDDL translation rewrites sys.argv and
redirects stdout), so every call into an engine must hold ENGINE_LOCK.
"""

import dataclasses
import json
import os
import shutil
import tempfile
import threading

# `import alfworld` creates $ALFWORLD_DATA (default ~/.cache/alfworld) when it is missing; point
# it at a scratch folder unless the user set it, so importing never writes into their home.
os.environ.setdefault("ALFWORLD_DATA", os.path.join(os.environ.get("TMPDIR", "/tmp"), "viper-alfworld-data"))

import textworld  # noqa: E402
from alfworld.agents.environment.alfred_tw_env import AlfredDemangler, AlfredExpert, AlfredInfos  # noqa: E402

from games import GameListError, read_game  # noqa: E402

ENGINE_LOCK = threading.Lock()
_REQUEST_INFOS = textworld.EnvInfos(won=True, admissible_commands=True, facts=True,
                                    extras=["gamefile", "expert_plan"])
_TASK_PREFIX = "Your task is to: "


@dataclasses.dataclass
class EngineState:
    text: str
    admissible_commands: list
    won: bool
    expert_action: str
    facts: list  # textworld Propositions with demangled names ("inreceptacle(apple 1, fridge 1)")


def goal_of(welcome_text):
    """The goal sentence of the intro text, without its final period."""
    at = welcome_text.rfind(_TASK_PREFIX)
    if at < 0:
        return ""
    goal = welcome_text[at + len(_TASK_PREFIX):].strip()
    return goal[:-1] if goal.endswith(".") else goal


# ALFWorld's scripts/patch_tw-pddl.py (2.1.1 -> 2.1.2): a `help` action in the domain, "You arrive
# at {r.name}." instead of the location, and "move O to R" instead of "put O in/on R".
_HELP_ACTION = "(:action help\n    :parameters (?a - agent)\n    :precondition\n        ()\n    :effect\n        (and\n            (checked ?a)\n        )\n)\n"
_HELP_TEXT = ("\nAvailable commands:\n"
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
              "  slice (object) with (object):     slice an object using a sharp object\n")
_HELP_GRAMMAR = "\naction help {\n    template :: \"help\";\n    feedback :: \"" + _HELP_TEXT + "\";\n}\n"


def patch_to_212(game):
    """The game's JSON as ALFWorld's patch script leaves it (2.1.2+)."""
    before, after = game["pddl_domain"].rsplit(")", 1)
    game = dict(game, pddl_domain=f"{before}{_HELP_ACTION}){after}")
    grammar = game["grammar"].replace("You arrive at {lend.name}.", "You arrive at {r.name}.")
    grammar = grammar.replace("put {o} in/on {r}", "move {o} to {r}")
    grammar = grammar.replace("You put the {o.name} in/on the {r.name}.", "You move the {o.name} to the {r.name}.")
    game["grammar"] = grammar + _HELP_GRAMMAR
    return game


class AlfworldGame:
    """A loaded game; reset() restarts it without re-reading the file. Caller holds ENGINE_LOCK.
    With data_version "2.1.3" a 2.1.1 file is played as ALFWorld's patch script makes it."""

    def __init__(self, path, data_version="2.1.1"):
        game = read_game(path)  # a clear error for a missing or malformed file before the engine sees it
        self.path = path
        self.data_version = data_version
        play_path, self._scratch = path, None
        if data_version != "2.1.1" and "move {o} to {r}" not in game["grammar"]:
            # The handcoded expert reads traj_data.json beside the game file at every reset, so the
            # patched copy lives in a folder of its own with a link to it, for the game's lifetime.
            self._scratch = tempfile.mkdtemp(prefix="viper-alfworld-212-")
            play_path = os.path.join(self._scratch, "game.tw-pddl")
            with open(play_path, "w", encoding="utf-8") as f:
                json.dump(patch_to_212(game), f)
            os.symlink(os.path.join(os.path.dirname(os.path.abspath(path)), "traj_data.json"),
                       os.path.join(self._scratch, "traj_data.json"))
        try:
            # Fresh wrapper instances per game: ALFWorld's wrappers keep per-env state.
            self._env = textworld.start(play_path, _REQUEST_INFOS, wrappers=[
                AlfredDemangler(shuffle=False), AlfredInfos, AlfredExpert("handcoded")])
        except Exception as e:  # the engine reports parse errors with many exception types
            raise GameListError(f"the ALFWorld engine cannot load {path}: {type(e).__name__}: {e}") from None

    def __del__(self):
        if getattr(self, "_scratch", None):
            shutil.rmtree(self._scratch, ignore_errors=True)

    def reset(self):
        return self._state(self._env.reset())

    def step(self, command):
        state, _, _ = self._env.step(command)
        return self._state(state)

    @staticmethod
    def _state(game_state):
        plan = game_state.get("extra.expert_plan") or []
        return EngineState(
            text=game_state.feedback,
            admissible_commands=list(game_state["admissible_commands"]),
            won=bool(game_state["won"]),
            expert_action=plan[0] if plan else "",
            facts=list(game_state.get("facts") or []),
        )
