#!/usr/bin/env bash
# learner.lockstep makes PPO a function of the seeds, not of the processes' speed: the same short
# run (learner + 2 actors, ground-truth descriptions, no captioner) twice, once on both cores and
# once with every process squeezed onto one core, must learn from the same episodes in the same
# order and end with the same weights, bit for bit (one machine, one binary). Then the audit of
# each. Usage: lockstep_determinism_test.sh VIPER_BINARY WORK_DIR
set -euo pipefail
VIPER=$1
WORK=$2
rm -rf "$WORK"
mkdir -p "$WORK"
"$VIPER" policy init --out "$WORK/policy" --vocab-games 40 --hidden 32 --layers 1 --heads 2 --kv-heads 1 --ffn 64 > /dev/null
write_config() {  # run-dir port
  cat > "$1.yaml" <<YAML
run: {name: lockstep, dir: $1, seed: 11, auth_token: "lockstep-test-token"}
policy: {base: $WORK/policy, perception: ground_truth, temperature: 0.7}
learner: {port: $2, updates: 4, lockstep: true, episodes_per_update: 6, max_policy_lag: 0,
          checkpoint_every: 4, keep_checkpoints: 1}
ppo: {epochs: 2, minibatch_size: 32, entropy_coef: 0.1}
actors: {count: 2, envs_per_actor: 2}
env: {episode_cap: 15}
YAML
}
write_config "$WORK/a" 50370
write_config "$WORK/b" 50380
"$VIPER" cluster --config "$WORK/a.yaml" > "$WORK/a.out" 2>&1 || { tail -n 30 "$WORK/a.out"; exit 1; }
# One core for everything: the actors and the learner interleave differently from the first run.
taskset -c 0 "$VIPER" cluster --config "$WORK/b.yaml" > "$WORK/b.out" 2>&1 || { tail -n 30 "$WORK/b.out"; exit 1; }
for r in a b; do "$VIPER" learner audit --run "$WORK/$r/lockstep" > "$WORK/$r.audit.json"; done
python3 - "$WORK/a/lockstep" "$WORK/b/lockstep" "$WORK/a.audit.json" "$WORK/b.audit.json" <<'PY'
import csv, glob, hashlib, json, os, sys
a, b = sys.argv[1], sys.argv[2]

def used(run):  # (update, actor, seq) of every episode learned from; incarnations differ per run
    rows = [l.rstrip("\n").split("\t") for l in open(os.path.join(run, "episodes_used.tsv"))]
    return sorted((int(r[4]), r[0], int(r[2]), int(r[3])) for r in rows if r[5] == "used")

def learning(run):  # the columns that are functions of the data (not of the clock)
    keep = ("update", "version", "env_steps", "episodes", "success", "policy_loss", "value_loss",
            "entropy", "approx_kl", "clip_fraction", "grad_norm", "explained_variance")
    return [{k: row[k] for k in keep} for row in csv.DictReader(open(os.path.join(run, "metrics.csv")))]

def weights(run):
    ckpt = sorted(glob.glob(os.path.join(run, "checkpoints", "ckpt-*")))[-1]
    files = sorted(glob.glob(os.path.join(ckpt, "**", "*.safetensors"), recursive=True))
    assert files, f"no safetensors in {ckpt}"
    return {os.path.relpath(f, ckpt): hashlib.sha256(open(f, "rb").read()).hexdigest() for f in files}

ua, ub = used(a), used(b)
assert len(ua) == 4 * 6, f"expected 24 episodes learned from, got {len(ua)}"
for u in range(4):
    per_actor = {}
    for (upd, actor, _, version) in ua:
        if upd == u:
            assert version == u, f"update {u + 1} learned from an episode of version {version}"
            per_actor[actor] = per_actor.get(actor, 0) + 1
    assert per_actor == {"actor-0": 3, "actor-1": 3}, f"update {u + 1}: {per_actor}"
assert ua == ub, f"the two runs learned from different episodes:\n{ua}\n{ub}"
la, lb = learning(a), learning(b)
assert len(la) == 4, la
assert la == lb, "metrics differ:\n" + "\n".join(f"{x}\n{y}" for x, y in zip(la, lb) if x != y)
wa, wb = weights(a), weights(b)
assert wa == wb, f"final weights differ: {wa} vs {wb}"
for path in sys.argv[3:]:
    audit = json.load(open(path))
    assert audit["handed_out_twice"] == 0 and audit["unknown"] == 0, audit
    assert audit["used"] == 24, audit
print(f"lockstep_determinism_test: both runs learned from the same 24 episodes in 4 updates; "
      f"metrics equal (last policy_loss {la[-1]['policy_loss']}, kl {la[-1]['approx_kl']}); "
      f"final weights identical ({len(wa)} files)")
PY
