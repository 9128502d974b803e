#!/usr/bin/env bash
# The differential test: ALFWorld's own engine plays a fixed sample of the real games (the first
# game of every task type in valid_seen and in the train sample: the expert's episode and seeded
# random admissible commands for 30 steps, seeds 1 and 2; and valid_seen's again with the 2.1.2+
# grammar ALFWorld's patch script makes, seed 1), and the built-in engine must give the
# same text, admissible commands and won at every step. A planted difference must be caught.
# Usage: alfworld_diff_test.sh VIPER ENGINE_PYTHON SOURCE_DIR GAMES_DIR
set -euo pipefail
viper="$1" python="$2" source_dir="$3" games_dir="$4"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
for split in valid_seen valid_train; do
  archive="$games_dir/alfworld-$split.tar.xz"
  [ -f "$archive" ] || { echo "FAIL: $archive is missing (the real ALFWorld games)"; exit 1; }
  tar -xJf "$archive" -C "$work"
  "$python" -W ignore "$source_dir/env/alfworld/record_transcripts.py" --data "$work" --split "$split" \
    --tasks-sample 1 --seeds 1,2 --out "$work/transcripts.jsonl" 2>&1 | tail -1
done
# The same files as ALFWorld's patch script makes them (2.1.2+ grammar), valid_seen, seed 1.
"$python" -W ignore "$source_dir/env/alfworld/record_transcripts.py" --data "$work" --split valid_seen \
  --tasks-sample 1 --seeds 1 --data-version 2.1.3 --out "$work/transcripts.jsonl" 2>&1 | tail -1
episodes=$(wc -l < "$work/transcripts.jsonl")
[ "$episodes" -eq 48 ] || { echo "FAIL: expected 48 episodes (12 games x 3 + 6 x 2), recorded $episodes"; exit 1; }
"$viper" env diff --transcripts "$work/transcripts.jsonl" --data "$work" --json > "$work/diff.json" || true
python3 - "$work/diff.json" <<'PY'
import json, sys
d = json.load(open(sys.argv[1]))
print(f"{d['episodes']} episodes, {d['steps']} steps, {d['episodes_differing']} differ: {d['mismatches']}")
assert d["episodes"] == 48 and d["steps"] > 48 * 10, d
assert d["episodes_differing"] == 0 and d["mismatches"] == {}, json.dumps(d["examples"], indent=1)[:4000]
PY
# A planted difference: one step's text changed in the copy must be found, and only that one.
python3 - "$work/transcripts.jsonl" "$work/planted.jsonl" <<'PY'
import json, sys
lines = [json.loads(l) for l in open(sys.argv[1])]
lines[3]["steps"][2]["text"] += " (planted)"
with open(sys.argv[2], "w") as f:
    f.writelines(json.dumps(l) + "\n" for l in lines)
PY
if "$viper" env diff --transcripts "$work/planted.jsonl" --data "$work" --json > "$work/planted.json"; then
  echo "FAIL: env diff exited 0 on a planted difference"; exit 1
fi
python3 -c "import json,sys; d=json.load(open(sys.argv[1])); assert d['mismatches']=={'text':1}, d['mismatches']; print('planted difference found:', d['mismatches'])" "$work/planted.json"
echo "PASS"
