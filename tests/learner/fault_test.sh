#!/usr/bin/env bash
# Fault test with real processes on loopback: a local cluster (learner + 2 actors, ground-truth
# descriptions so no captioner is needed), kill -9 of an actor mid-episode and of the learner
# mid-run (the launcher restarts both; the learner resumes from its checkpoint), then the ledger audit: every acknowledged
# episode handed to training at most once (used, stale or from a lost version), none twice.
# Usage: fault_test.sh VIPER_BINARY WORK_DIR
set -euo pipefail
VIPER=$1
WORK=$2
rm -rf "$WORK"
mkdir -p "$WORK"
"$VIPER" policy init --out "$WORK/policy" --vocab-games 40 --hidden 32 --layers 1 --heads 2 --kv-heads 1 --ffn 64 > /dev/null
cat > "$WORK/run.yaml" <<YAML
run: {name: fault, dir: $WORK, seed: 3, auth_token: "fault-test-token"}
policy: {base: $WORK/policy, perception: ground_truth}
learner: {port: 50270, updates: 12, steps_per_update: 120, checkpoint_every: 2, keep_checkpoints: 2}
ppo: {epochs: 1, minibatch_size: 40}
actors: {count: 2, envs_per_actor: 2}
YAML
LOG=$WORK/fault/logs/learner-0.log
wait_for() {  # pattern file seconds
  for _ in $(seq 1 $(( $3 * 5 ))); do
    grep -q "$1" "$2" 2>/dev/null && return 0
    sleep 0.2
  done
  echo "fault_test: timed out waiting for '$1' in $2"; tail -n 20 "$2" || true; return 1
}
"$VIPER" cluster --config "$WORK/run.yaml" > "$WORK/cluster1.out" 2>&1 &
CLUSTER=$!
wait_for "^update 2/" "$LOG" 240
ACTOR_PID=$(sed -n 's/^cluster: started actor-0 (pid \([0-9]*\)).*/\1/p' "$WORK/cluster1.out")
kill -9 "$ACTOR_PID"
echo "fault_test: killed actor-0 (pid $ACTOR_PID) with SIGKILL"
wait_for "actor-0 killed by signal 9; restarted" "$WORK/cluster1.out" 30
# Right after update 5: version 5 is out to the actors, the newest checkpoint holds version 4
# (checkpoint_every 2). The restarted learner must continue above version 5, or the actors, which
# only take versions newer than theirs, would never act for it again.
wait_for "^update 5/" "$LOG" 240
LEARNER_PID=$(sed -n 's/^cluster: started learner-0 (pid \([0-9]*\)).*/\1/p' "$WORK/cluster1.out")
# A run that finished before the kill would test nothing: fail loudly instead.
kill -0 "$LEARNER_PID" 2>/dev/null || { echo "fault_test: learner-0 ended before it could be killed"; tail -n 3 "$LOG"; exit 1; }
grep -q "^update 12/12" "$LOG" && { echo "fault_test: learner-0 finished before it could be killed"; exit 1; }
kill -9 "$LEARNER_PID"
echo "fault_test: killed learner-0 (pid $LEARNER_PID) with SIGKILL"
# The launcher restarts it, and it resumes from its newest checkpoint: one command, one run.
wait_for "learner-0 killed by signal 9; restarted" "$WORK/cluster1.out" 30
grep "learner-0 killed by signal 9; restarted" "$WORK/cluster1.out"
# The watchdog's output goes nowhere: a sleep holding ctest's pipe would keep the test open.
( sleep 420; kill -TERM "$CLUSTER" ) > /dev/null 2>&1 & WATCHDOG=$!
wait "$CLUSTER" || { echo "fault_test: the run did not finish within 7 minutes of the learner's restart"; tail -n 20 "$LOG"; exit 1; }
pkill -P "$WATCHDOG" 2> /dev/null || true
kill "$WATCHDOG" 2> /dev/null || true
grep -q "resumed from" "$LOG" || { echo "fault_test: the learner did not resume"; exit 1; }
grep "resumed from" "$LOG"
grep "versions 5..5 were published but not checkpointed" "$LOG" || {
  echo "fault_test: the restarted learner did not skip the lost version 5"; exit 1; }
grep -q "^update 12/12" "$LOG" || { echo "fault_test: the resumed run did not finish"; exit 1; }
"$VIPER" learner audit --run "$WORK/fault" | tee "$WORK/audit2.json"
python3 - "$WORK/audit2.json" <<'PY'
import json, sys
a = json.load(open(sys.argv[1]))
assert a["handed_out_twice"] == 0, a
assert a["unknown"] == 0, a
assert a["used"] > 0, a
assert a["used"] + a["stale"] + a["lost_version"] + a["pending"] == a["acknowledged"], a
print("fault_test: every acknowledged episode used once or counted as discarded:", a)
PY
