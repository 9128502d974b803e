#!/usr/bin/env bash
# A run across hosts: network namespaces joined by veth pairs through a bridge (in a switch
# namespace of its own, so nothing touches this machine's interfaces), each with its own address:
# two learner hosts (rank 0 and rank 1 of a 2-rank Gloo learner), two captioner hosts (replicas
# behind one name, captioner.viper, that the actors' clients balance over), three actor hosts and
# a monitor host. The real processes run on them (learner ppo, captioner serve, actor), reaching
# each other only over that network (run.bind 0.0.0.0, learner.host and captioner.host names of
# the hosts) and only over mutual TLS (a CA this test makes with openssl; a certificate per
# service name and per actor, tls.bind_actor_ids on), through a lockstep PPO run with captions;
# then the audit. The monitor runs Debian's Prometheus server scraping every
# process: `promtool check metrics` must be clean on every /metrics endpoint, and every query of
# deploy/grafana/viper-rl.json must return a series through Prometheus' HTTP API.
#
# With --faults, faults on the wire during the run (each with its recovery time: from the fault's
# end to the learner's next update, and the episodes re-sent, from the learner's duplicate count):
# 5 % packet loss (nftables) and 100 ± 20 ms delay each way (a relay on that host; this kernel has
# no netem) on actor0's link from the start; a 30 s partition of actor1; SIGKILL of every process
# on the learner host (rank 1, on its own host, then stops by itself, naming the lost rank), then a
# restart of both ranks; SIGKILL of captioner replica a, then a restart; SIGKILL of replica b for
# good. The run goes on and the audit is exact.
#
# Every namespace, process and /etc/netns file it made is removed on exit, also when it fails or
# is interrupted. Needs root (ip netns, nft).
# Usage: multihost_test.sh VIPER_BINARY WORK_DIR [--faults]
set -euo pipefail
VIPER=$(readlink -f "$1")
WORK=$2
FAULTS=0
[ "${3:-}" = "--faults" ] && FAULTS=1
NAME=multihost_test
[ $FAULTS = 1 ] && NAME=multihost_faults_test
[ "$(id -u)" = 0 ] || { echo "$NAME: needs root for ip netns (run as root or under sudo)"; exit 1; }
for tool in ip nft prometheus promtool curl openssl; do
  command -v $tool > /dev/null || { echo "$NAME: needs $tool (scripts/install_deps.sh installs it)"; exit 1; }
done
REPO=$(cd "$(dirname "$0")/../.." && pwd)
rm -rf "$WORK"
mkdir -p "$WORK/logs"
WORK=$(readlink -f "$WORK")
say() { echo "$NAME: $*"; }

PREFIX="vmh$$"  # namespaces: $PREFIX-sw (the bridge), $PREFIX-<host>
SUBNET=10.77.$(( $$ % 200 + 20 ))
declare -A ADDRESS=([learner]=$SUBNET.10 [learner-1]=$SUBNET.13 [captioner-a]=$SUBNET.11 [captioner-b]=$SUBNET.12
                    [actor0]=$SUBNET.20 [actor1]=$SUBNET.21 [actor2]=$SUBNET.22 [monitor]=$SUBNET.30)
HOSTS=(learner learner-1 captioner-a captioner-b actor0 actor1 actor2 monitor)

cleanup() {
  local status=$?
  trap - EXIT INT TERM
  for h in "${HOSTS[@]}" sw; do
    local ns="$PREFIX-$h"
    ip netns list 2> /dev/null | grep -q "^$ns\b" || continue
    ip netns pids "$ns" 2> /dev/null | xargs -r kill -9 2> /dev/null || true
    ip netns del "$ns" 2> /dev/null || true
    rm -rf "/etc/netns/$ns"
  done
  if ip netns list | grep -q "^$PREFIX-"; then
    echo "$NAME: namespaces left behind: $(ip netns list | grep "^$PREFIX-" | tr '\n' ' ')"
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
    # The hosts' name service: both captioner replicas behind one name, as a headless
    # Kubernetes Service gives (`ip netns exec` mounts this over /etc/hosts).
    mkdir -p "/etc/netns/$PREFIX-$h"
    printf '127.0.0.1 localhost\n%s captioner.viper\n%s captioner.viper\n%s learner.viper\n' \
      "${ADDRESS[captioner-a]}" "${ADDRESS[captioner-b]}" "${ADDRESS[learner]}" > "/etc/netns/$PREFIX-$h/hosts"
  done
  if [ $FAULTS = 1 ]; then
    # actor0 reaches the services through its delay relay: their names lead to the relay's
    # loopback addresses there (so TLS still checks the services' names), and the relay goes on
    # to the hosts under other names.
    printf '127.0.0.1 localhost\n127.0.0.2 learner.viper\n127.0.0.3 captioner.viper\n%s learner-host.viper\n%s captioner-hosts.viper\n%s captioner-hosts.viper\n' \
      "${ADDRESS[learner]}" "${ADDRESS[captioner-a]}" "${ADDRESS[captioner-b]}" > "/etc/netns/$PREFIX-actor0/hosts"
  fi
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
  say "$5 not reachable at $2:$3 from $1 after $4 s"; return 1
}

make_hosts
say "hosts $(for h in "${HOSTS[@]}"; do printf '%s=%s ' "$h" "${ADDRESS[$h]}"; done)"
# The hosts are separate: the learner's own loopback does not reach a captioner.
on learner bash -c "exec 3<>/dev/tcp/127.0.0.1/50471" 2> /dev/null && { say "namespaces share loopback"; exit 1; }

# The PKI: a CA; a certificate per service name (the learner's, the captioners' shared name) and
# one per actor naming its id (CN actor-<i>), which the learner checks (tls.bind_actor_ids).
P=$WORK/pki
mkdir -p "$P"
source "$REPO/tests/deploy/pki.sh"
make_ca "$P" ca
make_cert "$P" learner ca DNS:learner.viper serverAuth
make_cert "$P" captioner ca DNS:captioner.viper serverAuth
for i in 0 1 2; do make_cert "$P" "actor-$i" ca "DNS:actor-$i.viper" clientAuth; done

"$VIPER" policy init --out "$WORK/policy" --vocab-games 40 --hidden 32 --layers 1 --heads 2 --kv-heads 1 --ffn 64 > /dev/null
"$VIPER" captioner train --out "$WORK/captioner" --max-steps 20 --minutes 0 --games 4 --threads 1 > "$WORK/logs/captioner-train.log" 2>&1
TOKEN=multihost-test-token
echo "$TOKEN" > "$WORK/token"
write_config() {  # file certificate-name tls-extra
  cat > "$1" <<YAML
run: {name: multihost, dir: $WORK/runs, seed: 5, auth_token: "$TOKEN", bind: 0.0.0.0}
tls: {ca_file: $P/ca.pem, cert_file: $P/$2.pem, key_file: $P/$2.key, mutual: true$3}
policy: {base: $WORK/policy, perception: caption, temperature: 0.7}
captioner: {model: $WORK/captioner, host: captioner.viper, port: 50471}
learner: {host: learner.viper, port: 50470, ranks: 2, updates: 100000, lockstep: true, episodes_per_update: 6,
          max_policy_lag: 0, checkpoint_every: 1, keep_checkpoints: 2, metrics_port: 9470}
ppo: {epochs: 1, minibatch_size: 32}
actors: {count: 3, envs_per_actor: 2, metrics_port_base: 9480}
env: {episode_cap: 12}
YAML
}
write_config "$WORK/learner.yaml" learner ", bind_actor_ids: true"
for i in 0 1 2; do write_config "$WORK/actor-$i.yaml" "actor-$i" ""; done

start_captioner() {  # replica (a or b)
  ip netns exec "$PREFIX-captioner-$1" "$VIPER" captioner serve --model "$WORK/captioner" --address 0.0.0.0 \
    --port 50471 --metrics-address "0.0.0.0:9461" --auth-token-file "$WORK/token" --tls-ca-file "$P/ca.pem" \
    --tls-cert-file "$P/captioner.pem" --tls-key-file "$P/captioner.key" --tls-mutual >> "$WORK/logs/captioner-$1.log" 2>&1 &
}
# Rank 0 on the learner host serves the actors and the c10d store (learner.port + 1); rank 1 on its
# own host joins it by name, and their Gloo pairs connect host to host.
start_learner() {
  ip netns exec "$PREFIX-learner" "$VIPER" learner ppo --config "$WORK/learner.yaml" --rank 0 >> "$WORK/logs/learner.log" 2>&1 &
  LEARNER=$!
  ip netns exec "$PREFIX-learner-1" "$VIPER" learner ppo --config "$WORK/learner.yaml" --rank 1 >> "$WORK/logs/learner-1.log" 2>&1 &
  LEARNER1=$!
}
start_captioner a
start_captioner b
start_learner
for r in a b; do wait_for_port actor0 "${ADDRESS[captioner-$r]}" 50471 120 "captioner replica $r"; done
wait_for_port actor0 "${ADDRESS[learner]}" 50470 120 "the learner"

if [ $FAULTS = 1 ]; then
  # actor0's link: 5 % of its packets dropped on the way out (nftables), and 100 +- 20 ms added
  # each way by a relay on actor0's host that its actor talks to instead of the services.
  on actor0 nft add table inet faults
  on actor0 nft add chain inet faults out '{ type filter hook output priority 0; }'
  on actor0 nft add rule inet faults out oifname eth0 numgen random mod 100 '<' 5 counter drop
  ip netns exec "$PREFIX-actor0" python3 "$REPO/tests/deploy/delay_relay.py" --delay-ms 100 --jitter-ms 20 \
    127.0.0.2:50470=learner-host.viper:50470 127.0.0.3:50471=captioner-hosts.viper:50471 > "$WORK/logs/relay.log" 2>&1 &
  wait_for_port actor0 127.0.0.2 50470 30 "the delay relay"
fi

# TLS across hosts: a client without a certificate, and one with the CA only, are refused by name.
tls_refused() {  # what expected-substring health-args...
  local what=$1 expected=$2 out; shift 2
  if out=$(on actor2 "$VIPER" health "$@" 2>&1) || [[ "$out" != *"$expected"* ]]; then
    say "TLS refusal ($what) not as expected: $out"; exit 1
  fi
  say "refused over the bridge ($what): $out"
}
tls_refused "plaintext client to the learner" "speaks TLS and this client is plaintext" \
  --service learner --target learner.viper:50470 --auth-token-file "$WORK/token"
tls_refused "no client certificate, captioner" "requires a client certificate (mutual TLS)" \
  --service captioner --target captioner.viper:50471 --auth-token-file "$WORK/token" --tls-ca-file "$P/ca.pem"
on actor2 "$VIPER" health --service learner --target learner.viper:50470 --config "$WORK/actor-2.yaml" > "$WORK/health.json"
say "learner health over mutual TLS from actor2's host: $(cat "$WORK/health.json")"

# Prometheus on the monitor host, scraping every process over the network.
cat > "$WORK/prometheus.yml" <<YAML
global: {scrape_interval: 2s, scrape_timeout: 1s}
scrape_configs:
  - job_name: viper-learner
    static_configs: [{targets: ["${ADDRESS[learner]}:9470"]}]
  - job_name: viper-captioner
    static_configs: [{targets: ["${ADDRESS[captioner-a]}:9461", "${ADDRESS[captioner-b]}:9461"]}]
  - job_name: viper-actors
    static_configs: [{targets: ["${ADDRESS[actor0]}:9480", "${ADDRESS[actor1]}:9481", "${ADDRESS[actor2]}:9482"]}]
YAML
promtool check config "$WORK/prometheus.yml" > /dev/null
ip netns exec "$PREFIX-monitor" prometheus --config.file="$WORK/prometheus.yml" --storage.tsdb.path="$WORK/prometheus-data" \
  --web.listen-address=0.0.0.0:9090 > "$WORK/logs/prometheus.log" 2>&1 &
ACTORS=()
for i in 0 1 2; do
  ip netns exec "$PREFIX-actor$i" "$VIPER" actor --config "$WORK/actor-$i.yaml" --index "$i" > "$WORK/logs/actor-$i.log" 2>&1 &
  ACTORS+=($!)
done

promql() {  # instant query -> first value (0 when none)
  on monitor curl -sf "http://127.0.0.1:9090/api/v1/query" --data-urlencode "query=$1" 2> /dev/null |
    python3 -c 'import json,sys; r=json.load(sys.stdin)["data"]["result"]; print(r[0]["value"][1] if r else 0)' 2> /dev/null || echo 0
}
updates_done() { grep -c "^update [0-9]*/" "$WORK/logs/learner.log" 2> /dev/null || true; }
# wait_updates N SECONDS: until the learner's log shows N update lines in all (restarts included).
wait_updates() {
  for _ in $(seq 1 $(( $2 * 5 ))); do
    [ "$(updates_done)" -ge "$1" ] && return 0
    sleep 0.2
  done
  say "the learner did not reach $1 updates within $2 s"; tail -n 5 "$WORK/logs/learner.log"; return 1
}
now() { date +%s.%N; }
duplicates() { promql 'sum(increase(viper_learner_episodes_received_total{result="duplicate"}[30m]))'; }

PROMTOOL_FAILURES=0
check_endpoint() {  # host:port -- promtool's lint of one /metrics page, fetched over the network
  local lint
  lint=$(on monitor curl -sf "http://$1/metrics" | promtool check metrics 2>&1) || PROMTOOL_FAILURES=1
  say "promtool check metrics $1: ${lint:-clean}"
}
wait_updates 1 300
check_endpoint "${ADDRESS[learner]}:9470"

FAULT_REPORT=()
# recover NAME START_EPOCH DUPLICATES_BEFORE: waits for the learner's next update after the fault
# ended, then records the recovery time and the episodes acknowledged twice since the fault.
recover() {
  local before_updates=$(updates_done)
  wait_updates $(( before_updates + 1 )) 300
  local t=$(now)
  sleep 4  # two scrapes
  local dup=$(python3 -c "print(round(float('$(duplicates)') - float('$3')))")
  FAULT_REPORT+=("$(printf '%s: recovered in %.1f s (the next update), episodes re-sent and deduplicated: %s' "$1" "$(python3 -c "print($t - $2)")" "$dup")")
  say "${FAULT_REPORT[-1]}"
}
if [ $FAULTS = 1 ]; then
  wait_updates 3 300
  d0=$(duplicates)
  ip -n "$PREFIX-actor1" link set eth0 down
  say "actor1 partitioned (link down) for 30 s"
  sleep 30
  ip -n "$PREFIX-actor1" link set eth0 up
  recover "30 s partition of actor1" "$(now)" "$d0"

  wait_updates $(( $(updates_done) + 2 )) 300
  d0=$(duplicates)
  ip netns pids "$PREFIX-learner" | xargs -r kill -9
  wait "$LEARNER" 2> /dev/null || true
  say "SIGKILL of every process on the learner host (rank 0)"
  for _ in $(seq 1 300); do kill -0 "$LEARNER1" 2> /dev/null || break; sleep 0.2; done
  kill -9 "$LEARNER1" 2> /dev/null && say "rank 1 still ran 60 s after rank 0 was killed"
  RANK1_STATUS=0
  wait "$LEARNER1" || RANK1_STATUS=$?
  lost=$(grep -m1 "lost the other ranks" "$WORK/logs/learner-1.log" || true)
  [ "$RANK1_STATUS" != 0 ] && [ -n "$lost" ] || { say "rank 1 did not stop naming the lost rank (exit $RANK1_STATUS)"; tail -n 5 "$WORK/logs/learner-1.log"; exit 1; }
  say "rank 1 (on its own host) stopped by itself, exit $RANK1_STATUS: $lost"
  say "restarting both ranks"
  start_learner
  recover "SIGKILL of the learner host, restart" "$(now)" "$d0"
  grep "resumed from" "$WORK/logs/learner.log" | tail -1

  wait_updates $(( $(updates_done) + 2 )) 300
  d0=$(duplicates)
  ip netns pids "$PREFIX-captioner-a" | xargs -r kill -9
  say "SIGKILL of captioner replica a; restarting it"
  start_captioner a
  recover "SIGKILL of captioner replica a, restart" "$(now)" "$d0"

  wait_updates $(( $(updates_done) + 2 )) 300
  d0=$(duplicates)
  ip netns pids "$PREFIX-captioner-b" | xargs -r kill -9
  say "SIGKILL of captioner replica b, for good"
  recover "SIGKILL of captioner replica b (not restarted)" "$(now)" "$d0"
  dropped=$(on actor0 nft list chain inet faults out | sed -n 's/.*counter packets \([0-9]*\).*/\1/p')
  say "actor0's link dropped $dropped packets (5 %); relay: $(tail -n 1 "$WORK/logs/relay.log")"
  wait_updates $(( $(updates_done) + 2 )) 300
fi

check_metrics_and_dashboard() {
  local target failures=0
  for target in "${ADDRESS[captioner-a]}:9461" "${ADDRESS[actor0]}:9480" "${ADDRESS[actor1]}:9481" "${ADDRESS[actor2]}:9482"; do
    check_endpoint "$target"
  done
  [ $FAULTS = 1 ] || check_endpoint "${ADDRESS[captioner-b]}:9461"
  [ "$PROMTOOL_FAILURES" = 0 ] || failures=1
  on monitor python3 - "$REPO/deploy/grafana/viper-rl.json" "http://127.0.0.1:9090" "$WORK/dashboard.json" "$NAME" <<'PY' || failures=1
import json, sys, time, urllib.parse, urllib.request
dashboard, prom, out, name = sys.argv[1:5]
def get(path, **params):
    with urllib.request.urlopen(f"{prom}{path}?{urllib.parse.urlencode(params)}", timeout=10) as r:
        return json.load(r)
end = time.time()
start = end - 1800
def series(expr):  # over the run, as a dashboard draws it
    return get("/api/v1/query_range", query=expr, start=f"{start:.3f}", end=f"{end:.3f}", step="2")["data"]["result"]
targets = get("/api/v1/targets")["data"]["activeTargets"]
scraped = {r["metric"]["instance"] for r in series("up == 1")}
never = sorted({t["labels"]["instance"] for t in targets} - scraped)
print(f"{name}: Prometheus scraped {len(scraped)} of {len(targets)} targets successfully; never: {never or 'none'}")
per_replica = {r["metric"]["instance"]: float(r["value"][1])
               for r in get("/api/v1/query", query='sum by (instance) (max_over_time(viper_captioner_images_total[30m]))')["data"]["result"]}
print(f"{name}: images captioned per replica behind captioner.viper: {per_replica}")
exprs = [(p["title"], t["expr"]) for p in json.load(open(dashboard))["panels"] for t in p.get("targets", [])]
answered, empty = [], []
for title, expr in exprs:
    result = series(expr)
    (answered if result else empty).append({"panel": title, "expr": expr, "series": len(result)})
json.dump({"answered": answered, "empty": empty}, open(out, "w"), indent=1)
print(f"{name}: dashboard queries answered with a series: {len(answered)} of {len(exprs)}")
for e in empty:
    print(f"{name}:   no series: {e['panel']}: {e['expr']}")
balanced = len(per_replica) == 2 and all(v > 0 for v in per_replica.values())
if not balanced:
    print(f"{name}: the actors' requests did not reach both replicas")
sys.exit(1 if empty or never or len(targets) != 6 or not balanced else 0)
PY
  return $failures
}

# The learner runs until stopped: at least 8 updates and 6 scrapes of it, then the dashboard's
# queries over the run, as Grafana draws them, while every process still runs; then SIGTERM
# (the learner checkpoints and exits 0) and the audit.
for _ in $(seq 1 1500); do
  if [ "$(updates_done)" -ge 8 ] && [ "$(promql 'count_over_time(up{job="viper-learner"}[30m])')" -ge 6 ]; then break; fi
  kill -0 "$LEARNER" 2> /dev/null || break
  sleep 0.2
done
METRICS_STATUS=0
check_metrics_and_dashboard || METRICS_STATUS=1
TOTAL_DUPLICATES=$(duplicates)
kill -TERM "$LEARNER" 2> /dev/null || true
LEARNER_STATUS=0
wait "$LEARNER" || LEARNER_STATUS=$?
for _ in $(seq 1 300); do kill -0 "$LEARNER1" 2> /dev/null || break; sleep 0.2; done
kill -9 "$LEARNER1" 2> /dev/null && say "rank 1 still ran 60 s after rank 0 ended"
RANK1_STATUS=0
wait "$LEARNER1" || RANK1_STATUS=$?  # rank 0's end reaches it through the group
for pid in "${ACTORS[@]}"; do kill -TERM "$pid" 2> /dev/null || true; done
for pid in "${ACTORS[@]}"; do wait "$pid" 2> /dev/null || true; done
if [ "$LEARNER_STATUS" != 0 ]; then
  say "the learner exited with $LEARNER_STATUS"; tail -n 20 "$WORK/logs/learner.log"
  for i in 0 1 2; do tail -n 5 "$WORK/logs/actor-$i.log"; done
  exit 1
fi
[ "$METRICS_STATUS" = 0 ] || { say "metrics or dashboard check failed (above)"; exit 1; }
[ "$RANK1_STATUS" = 0 ] || { say "learner rank 1 exited with $RANK1_STATUS"; tail -n 10 "$WORK/logs/learner-1.log"; exit 1; }
UPDATES=$(sed -n 's/^learner: done at update \([0-9]*\).*/\1/p' "$WORK/logs/learner.log" | tail -1)
[ "${UPDATES:-0}" -ge 8 ] || { say "the learner stopped after ${UPDATES:-0} updates (< 8)"; tail -n 5 "$WORK/logs/learner.log"; exit 1; }
# Every update of rank 0 (since the last start) ran on rank 1 too, over the bridge.
RANK1_UPDATES=$(grep -c "^rank 1: update on" "$WORK/logs/learner-1.log" || true)
say "learner rank 1 on ${ADDRESS[learner-1]}: $(grep -m1 "joined 2 rank" "$WORK/logs/learner-1.log"); $RANK1_UPDATES updates"
[ "$RANK1_UPDATES" -ge "$UPDATES" ] || { say "rank 1 ran $RANK1_UPDATES updates, rank 0 $UPDATES"; exit 1; }
TLS_LINES=$(grep -h " TLS on " "$WORK/logs/learner.log" "$WORK/logs/captioner-a.log" | sort -u | head -n 2 | paste -sd ";" -)
say "servers: $TLS_LINES"
"$VIPER" learner audit --run "$WORK/runs/multihost" | tee "$WORK/audit.json"
python3 - "$WORK/runs/multihost/episodes_used.tsv" "$WORK/audit.json" "$UPDATES" "$NAME" "$FAULTS" <<'PY'
import collections, json, sys
rows = [l.rstrip("\n").split("\t") for l in open(sys.argv[1])]
updates, name, faults = int(sys.argv[3]), sys.argv[4], sys.argv[5] == "1"
used = collections.Counter(r[0] for r in rows if r[5] == "used")
share = 2 * updates  # lockstep: 6 episodes per update, 2 from each actor host
assert used == {"actor-0": share, "actor-1": share, "actor-2": share}, f"episodes learned from per actor host: {dict(used)}"
a = json.load(open(sys.argv[2]))
assert a["handed_out_twice"] == 0 and a["unknown"] == 0 and a["used"] == 3 * share, a
assert a["used"] + a["stale"] + a["lost_version"] + a["pending"] == a["acknowledged"], a
print(f"{name}: {updates} updates from 3 actor hosts ({share} episodes each) over the bridge; audit {a}")
PY
for line in "${FAULT_REPORT[@]}"; do say "report: $line"; done
[ $FAULTS = 1 ] && say "report: episodes acknowledged twice over the run (re-sent after a lost reply): $TOTAL_DUPLICATES"
exit 0
