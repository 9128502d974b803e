#!/usr/bin/env bash
# The differential test on the built-in generator's own games: `viper env export` writes the first
# game of every task type of valid_seen and valid_unseen in ALFWorld's file format (domain and
# grammar of a real 2.1.1 game), ALFWorld's own engine plays them (its expert's episode, seeded
# random commands for 30 steps, seeds 1 and 2; valid_seen again with the 2.1.2+ grammar, seed 1),
# and the built-in engine must give the same text, admissible commands and won at every step.
# Also: the rule-based expert wins every exported game through the built-in engine's reading of
# the files (so, by the test above, through ALFWorld's engine too: they are solvable as written);
# ALFWorld's handcoded expert's success is reported; export refuses a folder that holds games.
# Usage: alfworld_export_diff_test.sh VIPER ENGINE_PYTHON SOURCE_DIR GAMES_DIR
set -euo pipefail
viper="$1" python="$2" source_dir="$3" games_dir="$4"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
mkdir -p "$work/real"
tar -xJf "$games_dir/alfworld-valid_seen.tar.xz" -C "$work/real"
record() {
  "$python" -W ignore "$source_dir/env/alfworld/record_transcripts.py" --data "$work/exported" \
    --tasks-sample 1 --out "$work/transcripts.jsonl" "$@" 2>&1 | tail -1
}
for split in valid_seen valid_unseen; do
  "$viper" env export --split "$split" --games 40 --out "$work/exported" --like "$work/real"
  record --split "$split" --seeds 1,2
done
record --split valid_seen --seeds 1 --data-version 2.1.3
episodes=$(wc -l < "$work/transcripts.jsonl")
[ "$episodes" -eq 48 ] || { echo "FAIL: expected 48 episodes (12 games x 3 + 6 x 2), recorded $episodes"; exit 1; }
"$viper" env diff --transcripts "$work/transcripts.jsonl" --data "$work/exported" --json > "$work/diff.json" || true
python3 - "$work/diff.json" "$work/transcripts.jsonl" <<'PY'
import json, sys
d = json.load(open(sys.argv[1]))
print(f"exported games: {d['episodes']} episodes, {d['steps']} steps, {d['episodes_differing']} differ: {d['mismatches']}")
assert d["episodes"] == 48 and d["steps"] > 48 * 10, d
assert d["episodes_differing"] == 0 and d["mismatches"] == {}, json.dumps(d["examples"], indent=1)[:4000]
experts = [json.loads(l) for l in open(sys.argv[2]) if json.loads(l)["policy"] == "expert"]
won = sum(e["steps"][-1]["won"] for e in experts)
print(f"ALFWorld's handcoded expert won {won} of {len(experts)} exported games it played")
assert len(experts) == 18, len(experts)
PY
for split in valid_seen valid_unseen; do
  "$viper" eval --agents expert --split "$split" --env-data "$work/exported" --episode-cap 50 > "$work/eval.txt" 2>&1
  line=$(grep '^expert |' "$work/eval.txt" | head -1)
  echo "rule-based expert on 40 exported $split games: $line"
  [ "$(echo "$line" | awk -F'|' '{gsub(/ /, "", $8); print $8}')" = "1.00" ] || { cat "$work/eval.txt"; echo "FAIL: an exported game was not won"; exit 1; }
done
if "$viper" env export --split valid_seen --games 2 --out "$work/exported" --like "$work/real" 2> "$work/err"; then
  echo "FAIL: export into a split folder that holds games succeeded"; exit 1
fi
grep -q "already holds games" "$work/err" || { cat "$work/err"; echo "FAIL: wrong message"; exit 1; }
echo "refused: $(cat "$work/err")"
echo "PASS"
