#!/usr/bin/env bash
# BC and PPO as the quickstart trains them, with the real expert's demonstrations added: ALFWorld's
# handcoded expert's recorded episodes on the train games (record_transcripts.py) are replayed
# through the built-in engine's reading of the same files, which renders their frames, and join
# the quickstart's built-in demonstrations. Then the Table-1 rows on real valid_seen and the
# built-in valid_unseen (scripts/real_games_table.sh). Run scripts/quickstart.sh first (captioner,
# demonstrations, the PPO config).
#   scripts/real_games_training.sh ALFWORLD_DATA TRANSCRIPTS
set -euo pipefail
cd "$(dirname "$0")/.."
DATA="${1:?usage: real_games_training.sh ALFWORLD_DATA TRANSCRIPTS}"
TRANSCRIPTS="${2:?usage: real_games_training.sh ALFWORLD_DATA TRANSCRIPTS}"
VIPER=${VIPER:-build/cli/viper}
OUT=runs/real-mixed
CAPTIONER=runs/captioner
[ -f runs/quickstart/demos/manifest.json ] || { echo "run scripts/quickstart.sh first"; exit 2; }
mkdir -p "$OUT"
echo "== the real expert's train episodes, replayed with frames (cap 50, as they were recorded)"
rm -rf "$OUT/demos-real"
$VIPER expert --split train --env-data "$DATA" --transcripts "$TRANSCRIPTS" --episode-cap 50 \
  --out "$OUT/demos-real"
echo "== one demonstrations folder naming both (paths relative to it)"
rm -rf "$OUT/demos-mixed"; mkdir -p "$OUT/demos-mixed"
python3 - "$OUT/demos-mixed" runs/quickstart/demos "$OUT/demos-real" <<'PY'
import json, os, sys
out, parts = sys.argv[1], sys.argv[2:]
episodes = []
for part in parts:
    m = json.load(open(os.path.join(part, "manifest.json")))
    rel = os.path.relpath(part, out)
    for e in m["episodes"]:
        episodes.append(dict(e, dir=os.path.join(rel, e["dir"])))
won = [sum(e["won"] for e in json.load(open(os.path.join(p, "manifest.json")))["episodes"]) for p in parts]
json.dump({"format": "viper-demos/1", "episodes": episodes}, open(os.path.join(out, "manifest.json"), "w"), indent=1)
print(f"{len(episodes)} episodes; won: built-in {won[0]}, real {won[1]}")
PY
echo "== BC (as the quickstart: 8 epochs, best valid_seen epoch kept)"
$VIPER policy init --out "$OUT/policy-init"
rm -rf "$OUT/bc"
$VIPER learner bc --policy "$OUT/policy-init" --demos "$OUT/demos-mixed" --out "$OUT/bc" \
  --perception caption --captioner "$CAPTIONER" --epochs 8 --lr 5e-3 --eval-games 40 --threads 2
echo "== PPO (configs/quickstart.yaml on top of this BC policy)"
sed -e 's#runs/quickstart/bc/best#runs/real-mixed/bc/best#' -e 's/name: quickstart-ppo/name: real-mixed-ppo/' \
  configs/quickstart.yaml > "$OUT/ppo.yaml"
rm -rf runs/real-mixed-ppo
$VIPER cluster --config "$OUT/ppo.yaml"
$VIPER learner audit --run runs/real-mixed-ppo
PPO=$(ls -d runs/real-mixed-ppo/checkpoints/ckpt-* | tail -1)
$VIPER curves --bc "$OUT/bc/bc_log.json" --ppo runs/real-mixed-ppo/metrics.csv --out "$OUT/curves.png"
echo "== Table-1 rows"
scripts/real_games_table.sh "$DATA" "$OUT/bc/best" "$PPO" "$CAPTIONER"
