"""Times ALFWorld's own engine replaying recorded command sequences (for `viper bench alfred`).

    replay_speed.py --data DIR --transcripts F.jsonl [--episodes N]

Prints one JSON object: steps, step_seconds, steps_per_s (a step includes the engine's admissible
commands, which TextWorld computes on every step), loads, load_seconds (parsing a game file,
which gym's reset repeats), resets, reset_seconds.
"""

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from engine import AlfworldGame  # noqa: E402
from games import resolve_data_root  # noqa: E402


def main(argv):
    p = argparse.ArgumentParser()
    p.add_argument("--data", required=True)
    p.add_argument("--transcripts", required=True)
    p.add_argument("--episodes", type=int, default=8)
    args = p.parse_args(argv)
    root = resolve_data_root(args.data)
    episodes = []
    with open(args.transcripts, encoding="utf-8") as f:
        for line in f:
            if line.strip() and len(episodes) < args.episodes:
                episodes.append(json.loads(line))
    games, totals = {}, dict(steps=0, step_seconds=0.0, loads=0, load_seconds=0.0, resets=0, reset_seconds=0.0)
    for e in episodes:
        path = os.path.join(root, e["split"], e["game"], "game.tw-pddl")
        if path not in games:
            t = time.perf_counter()
            games[path] = AlfworldGame(path)
            totals["load_seconds"] += time.perf_counter() - t
            totals["loads"] += 1
        game = games[path]
        t = time.perf_counter()
        game.reset()
        totals["reset_seconds"] += time.perf_counter() - t
        totals["resets"] += 1
        t = time.perf_counter()
        for step in e["steps"][1:]:
            game.step(step["command"])
        totals["step_seconds"] += time.perf_counter() - t
        totals["steps"] += len(e["steps"]) - 1
    totals["steps_per_s"] = totals["steps"] / max(totals["step_seconds"], 1e-9)
    print(json.dumps(totals))


if __name__ == "__main__":
    main(sys.argv[1:])
