#!/usr/bin/env bash
# Installs, builds, and runs the whole embedded pipeline: the household environment and its
# expert, expert demonstrations with frames, the tiny Florence-2 captioner (trained on the env's
# frames, or cached in runs/captioner from an earlier run) and its precision/recall, the tiny
# policy (Llama architecture, WordLevel tokenizer) trained by BC on captioned demonstrations, PPO
# on the local cluster (captioning service + learner + 2 actors as processes), and the Table-1
# evaluation on valid_unseen: expert, random, BC, BC+PPO; then an explanation report (HTML) of one
# valid_unseen episode.
# Usage: scripts/quickstart.sh [--smoke]
set -euo pipefail
cd "$(dirname "$0")/.."
SMOKE=0
[ "${1:-}" = "--smoke" ] && SMOKE=1
start=$(date +%s)
stage() { echo "== [$1] $2  (at $(( $(date +%s) - start )) s)"; }
# VIPER=path/to/viper runs that binary instead of installing the build's dependencies and building
# one (a copy while you edit; the image of deploy/Dockerfile sets VIPER=/usr/local/bin/viper).
if [ -z "${VIPER:-}" ]; then
  scripts/install_deps.sh
  scripts/build.sh viper
  VIPER=build/cli/viper
fi
if [ $SMOKE = 1 ]; then OUT=runs/quickstart-smoke; else OUT=runs/quickstart; fi
mkdir -p "$OUT"

stage 1/11 "environment: valid_unseen statistics"
$VIPER env stats --split valid_unseen
stage 2/11 "expert on valid_unseen (the OOD split)"
$VIPER expert --split valid_unseen
stage 3/11 "expert demonstrations with frames"
LIMIT=$([ $SMOKE = 1 ] && echo 12 || echo 600)
$VIPER expert --split train --limit "$LIMIT" --out "$OUT/demos"
stage 4/11 "contact sheet of 16 frames"
$VIPER env contact-sheet --split valid_unseen --frames 16 --out "$OUT/contact_sheet.png"
# Budgets are counts, not minutes: the same seeds give the same captioner on any machine (up to
# float rounding); only the time differs (~9.5 min for 4,400 steps on the README's 2 cores).
if [ $SMOKE = 1 ]; then
  CAPTIONER=$OUT/captioner; CAPTION_STEPS=150; FRAMES=48; CAPTION_GAMES=200
else
  CAPTIONER=runs/captioner; CAPTION_STEPS=4400; FRAMES=600; CAPTION_GAMES=3553
fi
stage 5/11 "captioner: tiny Florence-2 trained on household frames ($CAPTIONER)"
cached_steps() { python3 -c "import json,sys; print(json.load(open(sys.argv[1])).get('steps', -1))" "$1" 2>/dev/null || echo -1; }
if [ $SMOKE = 0 ] && [ -f "$CAPTIONER/model.safetensors" ] && \
   [ "$(cached_steps "$CAPTIONER/training_info.json")" = "$CAPTION_STEPS" ]; then
  echo "using the captioner trained earlier ($CAPTIONER/training_info.json: $CAPTION_STEPS steps)"
else
  $VIPER captioner train --out "$CAPTIONER" --max-steps $CAPTION_STEPS --minutes 0 --games $CAPTION_GAMES --threads 2
fi
stage 6/11 "captioner: object-mention precision/recall on valid_unseen frames"
$VIPER captioner eval --model "$CAPTIONER" --split valid_unseen --max-frames $FRAMES
stage 7/11 "policy: tiny Llama + WordLevel tokenizer from the environment's vocabulary, random init"
$VIPER policy init --out "$OUT/policy-init"
stage 8/11 "behavioural cloning on captioned demonstrations (best valid_seen epoch kept)"
if [ $SMOKE = 1 ]; then BC_FLAGS="--epochs 1 --eval-games 6"; else BC_FLAGS="--epochs 8 --lr 5e-3 --eval-games 40 --threads 2"; fi
rm -rf "$OUT/bc"
$VIPER learner bc --policy "$OUT/policy-init" --demos "$OUT/demos" --out "$OUT/bc" \
  --perception caption --captioner "$CAPTIONER" $BC_FLAGS
stage 9/11 "PPO on the local cluster: captioning service + learner + 2 actors (processes)"
if [ $SMOKE = 1 ]; then CONFIG=configs/quickstart-smoke.yaml; else CONFIG=configs/quickstart.yaml; fi
RUN=runs/$(sed -n 's/^  name: *//p' "$CONFIG" | head -1)
# The sampling temperature PPO trained with (policy.temperature); the sampled rows use it.
TEMPERATURE=$(sed -n 's/^  temperature: *\([0-9.]*\).*/\1/p' "$CONFIG" | head -1)
TEMPERATURE=${TEMPERATURE:-1}
rm -rf "$RUN"   # a fresh PPO run on top of this BC policy (a crashed run resumes if not removed)
$VIPER cluster --config "$CONFIG"
PPO_CKPT=$(ls -d "$RUN"/checkpoints/ckpt-* | tail -1)
$VIPER learner audit --run "$RUN"
stage 10/11 "evaluation on valid_unseen (greedy; then sampled at T = $TEMPERATURE, mean of 3 draws), laid out like the paper's Table 1"
GAMES=$([ $SMOKE = 1 ] && echo 12 || echo 0)
DRAWS=$([ $SMOKE = 1 ] && echo 1 || echo "1 2 3")
# Each eval is one torch thread; two at a time fill the two cores (the stage took 195 s serially).
EVAL_ARGS=(--captioner "$CAPTIONER" --split valid_unseen --max-games $GAMES --json)
{
  $VIPER eval --agents expert,random --split valid_unseen --max-games $GAMES --json > "$OUT/eval_baselines.json"
  $VIPER eval --checkpoint "$OUT/bc/best" --name BC "${EVAL_ARGS[@]}" > "$OUT/eval_bc.json" & a=$!
  $VIPER eval --checkpoint "$PPO_CKPT" --name BC+PPO "${EVAL_ARGS[@]}" > "$OUT/eval_bc_ppo.json" & b=$!
  wait $a; wait $b  # each wait returns its eval's status, so set -e sees a failure
  # PPO trains the sampling policy: its success is measured too, over several draws of the sampler.
  for d in $DRAWS; do
    $VIPER eval --checkpoint "$OUT/bc/best" --name BC "${EVAL_ARGS[@]}" --sample --sample-seed $d --temperature $TEMPERATURE \
      > "$OUT/eval_bc_sampled_$d.json" & a=$!
    $VIPER eval --checkpoint "$PPO_CKPT" --name BC+PPO "${EVAL_ARGS[@]}" --sample --sample-seed $d --temperature $TEMPERATURE \
      > "$OUT/eval_bc_ppo_sampled_$d.json" & b=$!
    wait $a; wait $b
  done
} 2>&1
python3 - "$OUT" "$TEMPERATURE" $DRAWS <<'PY'
import json, sys
out, temperature, draws = sys.argv[1], sys.argv[2], sys.argv[3:]
rows = {}
for f in ("eval_baselines.json", "eval_bc.json", "eval_bc_ppo.json"):
    rows.update(json.load(open(f"{out}/{f}"))["rows"])
for stem, name in (("eval_bc_sampled", "BC"), ("eval_bc_ppo_sampled", "BC+PPO")):
    runs = [json.load(open(f"{out}/{stem}_{d}.json"))["rows"][name] for d in draws]
    mean = lambda xs: None if any(x is None for x in xs) else sum(xs) / len(xs)
    rows[f"{name}, sampled at T = {temperature} (mean of {len(runs)})"] = {
        "average_success": mean([r["average_success"] for r in runs]),
        "per_task": {t: {"success": mean([r["per_task"][t]["success"] for r in runs])} for t in runs[0]["per_task"]}}
tasks = [("pick_and_place_simple", "Pick"), ("look_at_obj_in_light", "Look"), ("pick_clean_then_place_in_recep", "Clean"),
         ("pick_heat_then_place_in_recep", "Heat"), ("pick_cool_then_place_in_recep", "Cool"), ("pick_two_obj_and_place", "Pick2")]
fmt = lambda v: "  -  " if v is None else f"{v:5.2f}"
lines = ["| agent (valid_unseen success) | " + " | ".join(t[1] for t in tasks) + " | Avg |",
         "|---|" + "---|" * (len(tasks) + 1)]
for name, r in rows.items():
    lines.append(f"| {name} | " + " | ".join(fmt(r["per_task"][t]["success"]) for t, _ in tasks) + f" | {fmt(r['average_success'])} |")
table = "\n".join(lines)
open(f"{out}/table.md", "w").write(table + "\n")
print(table)
PY
$VIPER curves --bc "$OUT/bc/bc_log.json" --ppo "$RUN/metrics.csv" --out "$OUT/curves.png"
stage 11/11 "explanations: integrated gradients of the BC+PPO policy's decisions on valid_unseen game 0"
EXPLAIN_STEPS=$([ $SMOKE = 1 ] && echo 3 || echo 0)
$VIPER explain --checkpoint "$PPO_CKPT" --captioner "$CAPTIONER" --split valid_unseen --game 0 \
  --max-steps $EXPLAIN_STEPS --out "$OUT/explain/valid_unseen-0"
echo "quickstart: done in $(( $(date +%s) - start )) s; outputs in $OUT/"
