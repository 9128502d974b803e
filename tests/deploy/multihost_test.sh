#!/usr/bin/env bash
# A run across hosts: network namespaces joined by veth pairs through a bridge (in a switch
# namespace of its own, so nothing touches this machine's interfaces), each with its own address:
# a learner host, a captioner host and three actor hosts. The real processes run on them
# (learner ppo, captioner serve, actor), reaching each other only over that network (run.bind
# 0.0.0.0, learner.host and captioner.host the hosts' addresses), through a short lockstep PPO run
# with captions; then the audit. A monitor host runs Debian's Prometheus server scraping every
# process: `promtool check metrics` must be clean on every /metrics endpoint, and every query of
# deploy/grafana/viper-rl.json must return a series through Prometheus' HTTP API. Every namespace and process it made is removed on exit, also
# when it fails or is interrupted. Needs root (ip netns).
# Usage: multihost_test.sh VIPER_BINARY WORK_DIR
set -euo pipefail
VIPER=$(readlink -f "$1")
WORK=$2
[ "$(id -u)" = 0 ] || { echo "multihost_test: needs root for ip netns (run as root or under sudo)"; exit 1; }
for tool in ip prometheus promtool curl; do
  command -v $tool > /dev/null || { echo "multihost_test: needs $tool (scripts/install_deps.sh installs it)"; exit 1; }
done
REPO=$(cd "$(dirname "$0")/../.." && pwd)
rm -rf "$WORK"
mkdir -p "$WORK/logs"
WORK=$(readlink -f "$WORK")

PREFIX="vmh$$"           # namespaces: $PREFIX-sw (the bridge), $PREFIX-<host>
SUBNET=10.77.$(( $$ % 200 + 20 ))
declare -A ADDRESS=([learner]=$SUBNET.10 [captioner]=$SUBNET.11 [actor0]=$SUBNET.20 [actor1]=$SUBNET.21 [actor2]=$SUBNET.22 [monitor]=$SUBNET.30)
HOSTS=(learner captioner actor0 actor1 actor2 monitor)

cleanup() {
  local status=$?
  trap - EXIT INT TERM
  for h in "${HOSTS[@]}" sw; do
    local ns="$PREFIX-$h"
    ip netns list 2> /dev/null | grep -q "^$ns\b" || continue
    ip netns pids "$ns" 2> /dev/null | xargs -r kill -9 2> /dev/null || true
    ip netns del "$ns" 2> /dev/null || true
  done
  if ip netns list | grep -q "^$PREFIX-"; then
    echo "multihost_test: namespaces left behind: $(ip netns list | grep "^$PREFIX-" | tr '\n' ' ')"
    status=1
  fi
  exit $status
}
trap cleanup EXIT
trap 'exit 130' INT TERM

make_hosts() {
  ip netns add "$PREFIX-sw"
  ip -n "$PREFIX-sw" link add br0 type bridge
  ip -n "$PREFIX-sw" link set br0 up
  for h in "${HOSTS[@]}"; do
    ip netns add "$PREFIX-$h"
    ip -n "$PREFIX-sw" link add "v-$h" type veth peer name eth0 netns "$PREFIX-$h"
    ip -n "$PREFIX-sw" link set "v-$h" master br0 up
    ip -n "$PREFIX-$h" addr add "${ADDRESS[$h]}/24" dev eth0
    ip -n "$PREFIX-$h" link set eth0 up
    ip -n "$PREFIX-$h" link set lo up
  done
}

on() { local h=$1; shift; ip netns exec "$PREFIX-$h" "$@"; }
# Background processes are started as `ip netns exec NS CMD &` directly, not through `on`: a
# function in the background is a subshell, and $! would be its pid, not the process's.

# port_open HOST ADDRESS PORT: from HOST, can a TCP connection to ADDRESS:PORT be made?
port_open() { on "$1" timeout 2 bash -c "exec 3<>/dev/tcp/$2/$3" 2> /dev/null; }

wait_for_port() {  # from-host address port seconds what
  for _ in $(seq 1 $(( $4 * 5 ))); do
    port_open "$1" "$2" "$3" && return 0
    sleep 0.2
  done
  echo "multihost_test: $5 not reachable at $2:$3 from $1 after $4 s"; return 1
}

make_hosts
echo "multihost_test: hosts $(for h in "${HOSTS[@]}"; do printf '%s=%s ' "$h" "${ADDRESS[$h]}"; done)"
# The hosts are separate: the learner's own loopback does not reach the captioner's.
on learner bash -c "exec 3<>/dev/tcp/127.0.0.1/50471" 2> /dev/null && { echo "multihost_test: namespaces share loopback"; exit 1; }

"$VIPER" policy init --out "$WORK/policy" --vocab-games 40 --hidden 32 --layers 1 --heads 2 --kv-heads 1 --ffn 64 > /dev/null
"$VIPER" captioner train --out "$WORK/captioner" --max-steps 20 --minutes 0 --games 4 --threads 1 > "$WORK/logs/captioner-train.log" 2>&1
TOKEN=multihost-test-token
echo "$TOKEN" > "$WORK/token"
cat > "$WORK/run.yaml" <<YAML
run: {name: multihost, dir: $WORK/runs, seed: 5, auth_token: "$TOKEN", bind: 0.0.0.0}
policy: {base: $WORK/policy, perception: caption, temperature: 0.7}
captioner: {model: $WORK/captioner, host: ${ADDRESS[captioner]}, port: 50471}
learner: {host: ${ADDRESS[learner]}, port: 50470, updates: 100000, lockstep: true, episodes_per_update: 6,
          max_policy_lag: 0, checkpoint_every: 1, keep_checkpoints: 2, metrics_port: 9470}
ppo: {epochs: 1, minibatch_size: 32}
actors: {count: 3, envs_per_actor: 2, metrics_port_base: 9480}
env: {episode_cap: 12}
YAML

ip netns exec "$PREFIX-captioner" "$VIPER" captioner serve --model "$WORK/captioner" --address 0.0.0.0 --port 50471 \
  --metrics-address "0.0.0.0:9461" --auth-token-file "$WORK/token" > "$WORK/logs/captioner.log" 2>&1 &
ip netns exec "$PREFIX-learner" "$VIPER" learner ppo --config "$WORK/run.yaml" --rank 0 > "$WORK/logs/learner.log" 2>&1 &
LEARNER=$!
wait_for_port actor0 "${ADDRESS[captioner]}" 50471 120 "the captioning service"
wait_for_port actor0 "${ADDRESS[learner]}" 50470 120 "the learner"
# Prometheus on the monitor host, scraping every process over the network.
cat > "$WORK/prometheus.yml" <<YAML
global: {scrape_interval: 2s, scrape_timeout: 1s}
scrape_configs:
  - job_name: viper-learner
    static_configs: [{targets: ["${ADDRESS[learner]}:9470"]}]
  - job_name: viper-captioner
    static_configs: [{targets: ["${ADDRESS[captioner]}:9461"]}]
  - job_name: viper-actors
    static_configs: [{targets: ["${ADDRESS[actor0]}:9480", "${ADDRESS[actor1]}:9481", "${ADDRESS[actor2]}:9482"]}]
YAML
promtool check config "$WORK/prometheus.yml" > /dev/null
ip netns exec "$PREFIX-monitor" prometheus --config.file="$WORK/prometheus.yml" --storage.tsdb.path="$WORK/prometheus-data" \
  --web.listen-address=0.0.0.0:9090 > "$WORK/logs/prometheus.log" 2>&1 &
ACTORS=()
for i in 0 1 2; do
  ip netns exec "$PREFIX-actor$i" "$VIPER" actor --config "$WORK/run.yaml" --index "$i" > "$WORK/logs/actor-$i.log" 2>&1 &
  ACTORS+=($!)
done
PROMTOOL_FAILURES=0
check_endpoint() {  # host:port — promtool's lint of one /metrics page, fetched over the network
  local lint
  lint=$(on monitor curl -sf "http://$1/metrics" | promtool check metrics 2>&1) || PROMTOOL_FAILURES=1
  echo "multihost_test: promtool check metrics $1: ${lint:-clean}"
}
# The learner's page while it runs (it exits at the end).
for _ in $(seq 1 1200); do grep -q "^update 1/" "$WORK/logs/learner.log" && break; sleep 0.2; done
check_endpoint "${ADDRESS[learner]}:9470"
check_metrics_and_dashboard() {
  local target failures=0
  for target in "${ADDRESS[captioner]}:9461" "${ADDRESS[actor0]}:9480" "${ADDRESS[actor1]}:9481" "${ADDRESS[actor2]}:9482"; do
    check_endpoint "$target"
  done
  [ "$PROMTOOL_FAILURES" = 0 ] || failures=1
  on monitor python3 - "$REPO/deploy/grafana/viper-rl.json" "http://127.0.0.1:9090" "$WORK/dashboard.json" <<'PY' || failures=1
import json, sys, urllib.parse, urllib.request
dashboard, prom, out = sys.argv[1:4]
def get(path, **params):
    with urllib.request.urlopen(f"{prom}{path}?{urllib.parse.urlencode(params)}", timeout=10) as r:
        return json.load(r)
import time
end = time.time()
start = end - 600
def series(expr):  # over the run, as a dashboard draws it (the learner may have exited by now)
    return get("/api/v1/query_range", query=expr, start=f"{start:.3f}", end=f"{end:.3f}", step="1")["data"]["result"]
targets = get("/api/v1/targets")["data"]["activeTargets"]
scraped = {r["metric"]["instance"] for r in series("up == 1")}
never = sorted({t["labels"]["instance"] for t in targets} - scraped)
print(f"multihost_test: Prometheus scraped {len(scraped)} of {len(targets)} targets successfully; never: {never or 'none'}")
exprs = [(p["title"], t["expr"]) for p in json.load(open(dashboard))["panels"] for t in p.get("targets", [])]
answered, empty = [], []
for title, expr in exprs:
    result = series(expr)
    (answered if result else empty).append({"panel": title, "expr": expr, "series": len(result)})
json.dump({"answered": answered, "empty": empty}, open(out, "w"), indent=1)
print(f"multihost_test: dashboard queries answered with a series: {len(answered)} of {len(exprs)}")
for e in empty:
    print(f"multihost_test:   no series: {e['panel']}: {e['expr']}")
sys.exit(1 if empty or never or len(targets) != 5 else 0)
PY
  return $failures
}
# The learner runs until stopped: at least 8 updates and 6 scrapes of it, then the dashboard's
# queries over the run, as Grafana draws them, while every process still runs; then SIGTERM
# (the learner checkpoints and exits 0) and the audit.
learner_scrapes() {
  on monitor curl -sf "http://127.0.0.1:9090/api/v1/query" --data-urlencode \
    'query=count_over_time(up{job="viper-learner"}[10m])' 2> /dev/null |
    python3 -c 'import json,sys; r=json.load(sys.stdin)["data"]["result"]; print(r[0]["value"][1] if r else 0)' 2> /dev/null || echo 0
}
for _ in $(seq 1 1500); do
  if grep -q "^update 8/" "$WORK/logs/learner.log" && [ "$(learner_scrapes)" -ge 6 ]; then break; fi
  kill -0 "$LEARNER" 2> /dev/null || break
  sleep 0.2
done
METRICS_STATUS=0
check_metrics_and_dashboard || METRICS_STATUS=1
kill -TERM "$LEARNER" 2> /dev/null || true
LEARNER_STATUS=0
wait "$LEARNER" || LEARNER_STATUS=$?
for pid in "${ACTORS[@]}"; do kill -TERM "$pid" 2> /dev/null || true; done
for pid in "${ACTORS[@]}"; do wait "$pid" 2> /dev/null || true; done
if [ "$LEARNER_STATUS" != 0 ]; then
  echo "multihost_test: the learner exited with $LEARNER_STATUS"; tail -n 20 "$WORK/logs/learner.log"
  for i in 0 1 2; do tail -n 5 "$WORK/logs/actor-$i.log"; done
  exit 1
fi
[ "$METRICS_STATUS" = 0 ] || { echo "multihost_test: metrics or dashboard check failed (above)"; exit 1; }
UPDATES=$(sed -n 's/^learner: done at update \([0-9]*\).*/\1/p' "$WORK/logs/learner.log" | tail -1)
[ "${UPDATES:-0}" -ge 8 ] || { echo "multihost_test: the learner stopped after ${UPDATES:-0} updates (< 8)"; tail -n 5 "$WORK/logs/learner.log"; exit 1; }
"$VIPER" learner audit --run "$WORK/runs/multihost" | tee "$WORK/audit.json"
python3 - "$WORK/runs/multihost/episodes_used.tsv" "$WORK/audit.json" "$UPDATES" <<'PY'
import collections, json, sys
rows = [l.rstrip("\n").split("\t") for l in open(sys.argv[1])]
updates = int(sys.argv[3])
used = collections.Counter(r[0] for r in rows if r[5] == "used")
share = 2 * updates  # lockstep: 6 episodes per update, 2 from each actor host
assert used == {"actor-0": share, "actor-1": share, "actor-2": share}, f"episodes learned from per actor host: {dict(used)}"
a = json.load(open(sys.argv[2]))
assert a["handed_out_twice"] == 0 and a["unknown"] == 0 and a["used"] == 3 * share, a
print(f"multihost_test: {updates} updates from 3 actor hosts ({share} episodes each) over the bridge; audit {a}")
PY
