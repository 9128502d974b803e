"""The playable games of an ALFWorld data folder, listed by ALFWorld's own rules.

A game is `json_2.1.1/<split>/<task-dir>/<trial>/game.tw-pddl` with `traj_data.json` beside it.
ALFWorld's loader (alfworld/agents/environment/alfred_tw_env.py) skips trials whose path
contains "movable" or "Sliced", trials without `game.tw-pddl`, and games whose JSON lacks
`solvable: true`. We apply the same rules, then sort by path so that game_index is stable
(ALFWorld itself keeps os.walk order, which differs between file systems).
"""

import dataclasses
import json
import os

DATA_VERSION_DIR = "json_2.1.1"
TASK_TYPES = (
    "pick_and_place_simple",
    "look_at_obj_in_light",
    "pick_clean_then_place_in_recep",
    "pick_heat_then_place_in_recep",
    "pick_cool_then_place_in_recep",
    "pick_two_obj_and_place",
)


class GameListError(Exception):
    """A data folder, split or game that cannot be used; the message names it."""


@dataclasses.dataclass(frozen=True)
class GameFile:
    name: str  # "<task-dir>/<trial>", relative to the split folder
    path: str  # absolute path of game.tw-pddl
    task_type: str


@dataclasses.dataclass
class SplitListing:
    games: list
    skipped: list  # (relative path, reason) of trials ALFWorld's rules leave out, for the log


def resolve_data_root(data_dir):
    """The folder holding the split folders: DIR/json_2.1.1, or DIR itself if it is that."""
    if not data_dir:
        raise GameListError("no ALFWorld data folder given (--data DIR)")
    if not os.path.isdir(data_dir):
        raise GameListError(f"ALFWorld data folder {data_dir} does not exist or is not a folder")
    nested = os.path.join(data_dir, DATA_VERSION_DIR)
    if os.path.isdir(nested):
        return os.path.abspath(nested)
    if os.path.basename(os.path.normpath(data_dir)) == DATA_VERSION_DIR:
        return os.path.abspath(data_dir)
    raise GameListError(
        f"ALFWorld data folder {data_dir} has no {DATA_VERSION_DIR}/ folder "
        f"(expected {data_dir}/{DATA_VERSION_DIR}/<split>/..., as alfworld-download lays it out)")


def available_splits(root):
    return sorted(d for d in os.listdir(root) if os.path.isdir(os.path.join(root, d)))


def _read_json(path):
    try:
        with open(path, "r", encoding="utf-8") as f:
            return json.load(f)
    except OSError as e:
        raise GameListError(f"cannot read {path}: {e.strerror}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise GameListError(f"{path} is not valid JSON: {e}") from None


def read_task_type(trial_dir):
    traj = _read_json(os.path.join(trial_dir, "traj_data.json"))
    task_type = traj.get("task_type") if isinstance(traj, dict) else None
    if task_type not in TASK_TYPES:
        raise GameListError(f"{trial_dir}/traj_data.json has task_type {task_type!r} "
                            f"(expected one of {', '.join(TASK_TYPES)})")
    return task_type


def read_game(path):
    """The game file's JSON, checked for the three parts the engine needs."""
    game = _read_json(path)
    if not isinstance(game, dict):
        raise GameListError(f"{path} is not a JSON object")
    missing = [k for k in ("pddl_domain", "grammar", "pddl_problem") if not isinstance(game.get(k), str)]
    if missing:
        raise GameListError(f"{path} lacks {', '.join(missing)}")
    return game


def _trial_reason_skipped(trial_dir):
    """Why ALFWorld's loader would leave this trial out, or None when it plays it."""
    if "movable" in trial_dir or "Sliced" in trial_dir:
        return "movable or sliced trial (ALFWorld skips these)"
    game_path = os.path.join(trial_dir, "game.tw-pddl")
    if not os.path.exists(game_path):
        return "no game.tw-pddl"
    try:
        game = _read_json(game_path)
    except GameListError:
        # Listed, so that Reset answers with what is wrong with the file (ALFWorld's loader
        # would stop at it) and the other games keep their indices.
        return None
    if not isinstance(game, dict) or "solvable" not in game:
        return "no 'solvable' key"
    if not game["solvable"]:
        return "unsolvable"
    return None


def list_split(root, split):
    """The split's playable games, sorted by name. Unknown split: GameListError naming the known."""
    split_dir = os.path.join(root, split)
    # "train" falls back to the 200-game train sample (valid_train) when there is no train folder,
    # as the built-in engine's GameLibrary does.
    if split == "train" and not os.path.isdir(split_dir) and os.path.isdir(os.path.join(root, "valid_train")):
        split_dir = os.path.join(root, "valid_train")
    if not split or "/" in split or split in (".", "..") or not os.path.isdir(split_dir):
        raise GameListError(f"unknown split {split!r} in {root} (has: {', '.join(available_splits(root)) or 'none'})")
    games, skipped = [], []
    for trial_dir, _, files in os.walk(split_dir):
        if "traj_data.json" not in files:
            continue
        name = os.path.relpath(trial_dir, split_dir)
        reason = _trial_reason_skipped(trial_dir)
        if reason is None:
            try:
                games.append(GameFile(name, os.path.join(trial_dir, "game.tw-pddl"), read_task_type(trial_dir)))
            except GameListError as e:
                reason = str(e)
        if reason is not None:
            skipped.append((name, reason))
    games.sort(key=lambda g: g.name)
    skipped.sort()
    return SplitListing(games, skipped)
