#!/usr/bin/env bash
# The run folder on a small tmpfs that fills up mid-run (root: it mounts the tmpfs). The learner
# must wait for space with one clear line, refuse episodes meanwhile (actors keep and resend
# them), leave no half-written checkpoint, ledger line or metrics row, and go on once space is
# freed; the run then finishes and the ledger audit is exact.
# Usage: disk_full_test.sh VIPER_BINARY WORK_DIR
set -euo pipefail
VIPER=$1
WORK=$2
say() { echo "disk_full_test: $*"; }
[ "$(id -u)" -eq 0 ] || { say "needs root to mount a tmpfs"; exit 1; }
umount "$WORK/runs" 2> /dev/null || true
rm -rf "$WORK"
mkdir -p "$WORK/runs"
mount -t tmpfs -o size=48m viper-disk-full "$WORK/runs"
PIDS=()
cleanup() {
  for p in "${PIDS[@]}"; do kill "$p" 2> /dev/null || true; done
  wait 2> /dev/null || true
  umount "$WORK/runs" 2> /dev/null || true
}
trap cleanup EXIT
"$VIPER" policy init --out "$WORK/policy" --vocab-games 40 --hidden 32 --layers 1 --heads 2 --kv-heads 1 --ffn 64 > /dev/null
cat > "$WORK/run.yaml" <<YAML
run: {name: full, dir: $WORK/runs, seed: 4, auth_token: "disk-full-token"}
policy: {base: $WORK/policy, perception: ground_truth}
learner: {port: 50370, updates: 8, steps_per_update: 120, checkpoint_every: 1, keep_checkpoints: 2, min_free_mb: 16}
ppo: {epochs: 1, minibatch_size: 40}
actors: {count: 2, envs_per_actor: 2}
YAML
RUN=$WORK/runs/full
# The processes' own output goes to the normal disk: a log on the full tmpfs would lose lines.
"$VIPER" learner ppo --config "$WORK/run.yaml" --rank 0 > "$WORK/learner.log" 2>&1 &
LEARNER=$!
PIDS+=($LEARNER)
for i in 0 1; do
  "$VIPER" actor --config "$WORK/run.yaml" --index $i > "$WORK/actor-$i.log" 2>&1 &
  PIDS+=($!)
done
wait_for() {  # pattern file seconds
  for _ in $(seq 1 $(( $3 * 5 ))); do
    grep -q "$1" "$2" 2> /dev/null && return 0
    sleep 0.2
  done
  say "timed out waiting for '$1' in $2"; tail -n 20 "$2" || true; return 1
}
wait_for "^update 2/" "$WORK/learner.log" 240
# Fill the tmpfs to the last byte.
dd if=/dev/zero of="$RUN/filler" bs=64K 2> /dev/null || true
FILLED_AT=$(date +%s.%N)
say "filled $(df -h --output=used,size "$WORK/runs" | tail -n 1)"
# The learner says so once: the intake refuses episodes below its reserve, or a write of its own
# found the disk full.
wait_for "refused until" "$WORK/learner.log" 120
grep -m1 "refused until" "$WORK/learner.log"
sleep 8
UPDATES_FULL=$(grep -c "^update " "$WORK/learner.log")
sleep 6
# Waiting, not training: no update while the disk is full, the learner still runs, and actors
# are told to come back later.
[ "$(grep -c "^update " "$WORK/learner.log")" -eq "$UPDATES_FULL" ] || { say "the learner went on updating with a full disk"; exit 1; }
kill -0 "$LEARNER" || { say "the learner exited on a full disk"; tail -n 5 "$WORK/learner.log"; exit 1; }
{ grep -h "SubmitEpisodes failed" "$WORK"/actor-*.log || true; } | head -n 1
# Nothing half-written: no unfinished checkpoint folder, every checkpoint complete, the ledger and
# metrics.csv end with a whole line.
if ls -d "$RUN"/checkpoints/.tmp-* > /dev/null 2>&1; then say "an unfinished checkpoint folder was left"; ls -la "$RUN/checkpoints"; exit 1; fi
for d in "$RUN"/checkpoints/ckpt-*; do [ -f "$d/state.json" ] || { say "$d is incomplete"; exit 1; }; done
for f in "$RUN/metrics.csv" "$RUN/episodes_used.tsv"; do
  [ ! -s "$f" ] || [ "$(tail -c 1 "$f" | od -An -c | tr -d ' ')" = '\n' ] || { say "$f ends in half a line"; exit 1; }
done
rm -f "$RUN/filler"
FREED_AT=$(date +%s.%N)
wait_for "space again" "$WORK/learner.log" 120
RESUMED_AT=$(date +%s.%N)
say "disk full for $(python3 -c "print(round($FREED_AT - $FILLED_AT, 1))") s; writing again $(python3 -c "print(round($RESUMED_AT - $FREED_AT, 1))") s after space was freed"
wait "$LEARNER" || { say "the learner failed after the disk had space again"; tail -n 10 "$WORK/learner.log"; exit 1; }
grep -q "^update 8/8" "$WORK/learner.log" || { say "the run did not finish"; exit 1; }
"$VIPER" learner audit --run "$RUN" | tee "$WORK/audit.json"
python3 - "$WORK/audit.json" <<'PY'
import json, sys
a = json.load(open(sys.argv[1]))
assert a["handed_out_twice"] == 0 and a["unknown"] == 0, a
assert a["used"] > 0 and a["used"] + a["stale"] + a["lost_version"] + a["pending"] == a["acknowledged"], a
print("disk_full_test: the audit after a full disk is exact:", a)
PY
