"""One ALFWorld game played by ALFWorld's own text engine (TextWorld's PDDL env + fast-downward),
with ALFWorld's demangled names and its handcoded expert, as alfworld.agents.environment plays it.

fast-downward runs in-process and is not thread-safe (its PDDL translation rewrites sys.argv and
redirects stdout), so every call into an engine must hold ENGINE_LOCK.
"""

import dataclasses
import os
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


class AlfworldGame:
    """A loaded game; reset() restarts it without re-reading the file. Caller holds ENGINE_LOCK."""

    def __init__(self, path):
        read_game(path)  # a clear error for a missing or malformed file before the engine sees it
        self.path = path
        try:
            # Fresh wrapper instances per game: ALFWorld's wrappers keep per-env state.
            self._env = textworld.start(path, _REQUEST_INFOS, wrappers=[
                AlfredDemangler(shuffle=False), AlfredInfos, AlfredExpert("handcoded")])
        except Exception as e:  # the engine reports parse errors with many exception types
            raise GameListError(f"the ALFWorld engine cannot load {path}: {type(e).__name__}: {e}") from None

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
