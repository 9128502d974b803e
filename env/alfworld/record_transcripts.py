"""Plays games through ALFWorld's own engine and writes what it said at every step, for the
differential test of the built-in engine (`viper env diff`).

    record_transcripts.py --data DIR --split S [--skip N] [--games N|all] [--tasks-sample K]
                          [--seeds 1,2,3] [--random-steps 30] [--expert-cap 50] --out F.jsonl

One JSON line per episode: {"game", "policy" ("expert" or "random"), "seed", "steps": [...]}
where steps[0] is the reset ({"text", "admissible", "won"}) and every later step adds the
"command" it answers. The expert is ALFWorld's handcoded one; random commands are drawn from
the engine's admissible list with random.Random(seed). Episodes are appended as they finish.
"""

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from engine import AlfworldGame  # noqa: E402
from games import GameListError, list_split, resolve_data_root  # noqa: E402
import random  # noqa: E402


def record(step_list, state, command=None):
    entry = {"text": state.text, "admissible": state.admissible_commands, "won": state.won}
    if command is not None:
        entry = {"command": command, **entry}
    step_list.append(entry)


def play(game, policy, seed, max_steps):
    state = game.reset()
    steps = []
    record(steps, state)
    rng = random.Random(seed)
    for _ in range(max_steps):
        if state.won:
            break
        if policy == "expert":
            command = state.expert_action
            if not command:
                break
        else:
            command = rng.choice(state.admissible_commands)
        state = game.step(command)
        record(steps, state, command)
    return steps


def pick_games(games, count, per_task):
    if per_task > 0:
        chosen, taken = [], {}
        for g in games:
            if taken.get(g.task_type, 0) < per_task:
                taken[g.task_type] = taken.get(g.task_type, 0) + 1
                chosen.append(g)
        return chosen
    return games if count == "all" else games[: int(count)]


def main(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", required=True)
    p.add_argument("--split", required=True)
    p.add_argument("--games", default="all", help="first N games, or all")
    p.add_argument("--skip", type=int, default=0,
                   help="leave out the first N games (to continue a recording)")
    p.add_argument("--tasks-sample", type=int, default=0, help="instead: the first K games of each task type")
    p.add_argument("--seeds", default="1,2,3")
    p.add_argument("--random-steps", type=int, default=30)
    p.add_argument("--expert-cap", type=int, default=50)
    p.add_argument("--data-version", default="2.1.1", choices=["2.1.1", "2.1.3"],
                   help="2.1.3: the files as ALFWorld's patch script makes them")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    try:
        games = list_split(resolve_data_root(args.data), args.split).games
    except GameListError as e:
        print(f"record_transcripts: {e}", file=sys.stderr)
        return 2
    if args.games != "all" and not args.games.isdigit():
        print("record_transcripts: --games must be a number or all", file=sys.stderr)
        return 2
    seeds = [int(s) for s in args.seeds.split(",") if s]
    if args.skip < 0:
        print("record_transcripts: --skip must be >= 0", file=sys.stderr)
        return 2
    chosen = pick_games(games[args.skip:], args.games, args.tasks_sample)
    start, steps_total = time.time(), 0
    with open(args.out, "a", encoding="utf-8") as out:
        for n, g in enumerate(chosen):
            game = AlfworldGame(g.path, args.data_version)
            runs = [("expert", 0, args.expert_cap)] + [("random", s, args.random_steps) for s in seeds]
            for policy, seed, cap in runs:
                steps = play(game, policy, seed, cap)
                steps_total += len(steps) - 1
                out.write(json.dumps({"split": args.split, "data_version": args.data_version, "game": g.name, "task_type": g.task_type,
                                      "policy": policy, "seed": seed, "steps": steps}) + "\n")
                out.flush()
            elapsed = time.time() - start
            print(f"record_transcripts: {n + 1}/{len(chosen)} games, {steps_total} steps, "
                  f"{steps_total / max(elapsed, 1e-9):.1f} steps/s", file=sys.stderr, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
