#!/usr/bin/env bash
# TLS on every service, with a CA this test makes with openssl:
#  1. refusals, each with its reason: a plaintext client, a client with another CA, a certificate
#     for another name, no client certificate under mutual TLS, a client certificate from another
#     CA, a TLS client against a plaintext server, the right TLS with a wrong token; an actor
#     whose CA is wrong ends at once with the reason instead of retrying; under
#     tls.bind_actor_ids, an actor presenting another actor's certificate is refused;
#  2. a short PPO run (`viper cluster`: captioner, learner, 2 actors) under mutual TLS, then
#     `viper learner audit`.
# Usage: tls_test.sh VIPER_BINARY WORK_DIR
set -euo pipefail
VIPER=$(realpath "$1")
WORK=$2
REPO=$(cd "$(dirname "$0")/../.." && pwd)
rm -rf "$WORK"
mkdir -p "$WORK/pki"
PIDS=()
cleanup() { for p in "${PIDS[@]}"; do kill "$p" 2> /dev/null || true; done; wait 2> /dev/null || true; }
trap cleanup EXIT
say() { echo "tls_test: $*"; }

# --- the PKI: a CA, another CA, server certificates for two names, client certificates from both CAs.
source "$REPO/tests/deploy/pki.sh"
P=$WORK/pki
make_ca "$P" ca
make_ca "$P" other-ca
make_cert "$P" server ca "DNS:localhost,IP:127.0.0.1" serverAuth
make_cert "$P" elsewhere ca "DNS:elsewhere.viper" serverAuth
make_cert "$P" client ca "DNS:actor.viper" clientAuth
make_cert "$P" stranger other-ca "DNS:actor.viper" clientAuth
echo "tls-test-token" > "$WORK/token"
echo "not-the-token" > "$WORK/wrong-token"

wait_port_file() {  # file
  for _ in $(seq 1 100); do [ -s "$1" ] && return 0; sleep 0.1; done
  say "no port file $1"; return 1
}
serve_env() {  # name port-file extra-flags...
  local name=$1 file=$2; shift 2
  "$VIPER" env serve --port 0 --port-file "$file" --auth-token-file "$WORK/token" "$@" > "$WORK/$name.log" 2>&1 &
  PIDS+=($!)
  wait_port_file "$file"
}
serve_env mutual "$WORK/mutual.port" --tls-ca-file "$P/ca.pem" --tls-cert-file "$P/server.pem" \
  --tls-key-file "$P/server.key" --tls-mutual
serve_env elsewhere "$WORK/elsewhere.port" --tls-ca-file "$P/ca.pem" --tls-cert-file "$P/elsewhere.pem" \
  --tls-key-file "$P/elsewhere.key"
serve_env plain "$WORK/plain.port"
MUTUAL=127.0.0.1:$(cat "$WORK/mutual.port")
ELSEWHERE=localhost:$(cat "$WORK/elsewhere.port")
PLAIN=127.0.0.1:$(cat "$WORK/plain.port")
grep -h "env service:" "$WORK/mutual.log" "$WORK/plain.log"

FAILURES=0
# refused WHAT EXPECTED-SUBSTRING health-args...: the call must fail and its message name the reason.
refused() {
  local what=$1 expected=$2; shift 2
  local out
  if out=$("$VIPER" health --service env "$@" 2>&1); then
    say "FAIL $what: accepted: $out"; FAILURES=$((FAILURES + 1)); return
  fi
  if [[ "$out" != *"$expected"* ]]; then
    say "FAIL $what: the message does not say '$expected': $out"; FAILURES=$((FAILURES + 1)); return
  fi
  say "refused ($what): $out"
}
MINE=(--tls-ca-file "$P/ca.pem" --tls-cert-file "$P/client.pem" --tls-key-file "$P/client.key")
refused "plaintext client" "speaks TLS and this client is plaintext" --target "$MUTUAL" --auth-token-file "$WORK/token"
refused "another CA" "is not signed by the CA in tls.ca_file $P/other-ca.pem" --target "$MUTUAL" \
  --auth-token-file "$WORK/token" --tls-ca-file "$P/other-ca.pem" --tls-cert-file "$P/client.pem" --tls-key-file "$P/client.key"
refused "certificate for another name" "certificate is for DNS:elsewhere.viper, not 'localhost'" \
  --target "$ELSEWHERE" --auth-token-file "$WORK/token" "${MINE[@]}"
refused "no client certificate under mutual TLS" "requires a client certificate (mutual TLS)" \
  --target "$MUTUAL" --auth-token-file "$WORK/token" --tls-ca-file "$P/ca.pem"
refused "client certificate from another CA" "refused this client's certificate" --target "$MUTUAL" \
  --auth-token-file "$WORK/token" --tls-ca-file "$P/ca.pem" --tls-cert-file "$P/stranger.pem" --tls-key-file "$P/stranger.key"
refused "TLS client, plaintext server" "does not speak TLS" --target "$PLAIN" --auth-token-file "$WORK/token" "${MINE[@]}"
refused "TLS right, token wrong" "token" --target "$MUTUAL" --auth-token-file "$WORK/wrong-token" "${MINE[@]}"
refused "a key that is not the certificate's" "is not the key of tls.cert_file" --target "$MUTUAL" \
  --auth-token-file "$WORK/token" --tls-ca-file "$P/ca.pem" --tls-cert-file "$P/client.pem" --tls-key-file "$P/server.key"
# The same server answers a right client, and a server without --tls-mutual one without a certificate.
"$VIPER" health --service env --target "$MUTUAL" --auth-token-file "$WORK/token" "${MINE[@]}" ||
  { say "FAIL: mutual TLS with the right client certificate was refused"; FAILURES=$((FAILURES + 1)); }
"$VIPER" health --service env --target "$ELSEWHERE" --auth-token-file "$WORK/token" --tls-ca-file "$P/ca.pem" \
  --tls-server-name elsewhere.viper ||
  { say "FAIL: TLS with --tls-server-name was refused"; FAILURES=$((FAILURES + 1)); }
# A server refuses to start with TLS it cannot use.
if out=$("$VIPER" env serve --port 0 --tls-ca-file "$P/ca.pem" --tls-cert-file "$P/server.pem" 2>&1); then
  say "FAIL: env serve started with a certificate and no key"; FAILURES=$((FAILURES + 1))
else
  say "refused (server without its key): $out"
fi

# --- the run under mutual TLS.
"$VIPER" policy init --out "$WORK/policy" --vocab-games 40 --hidden 32 --layers 1 --heads 2 --kv-heads 1 --ffn 64 > /dev/null
"$VIPER" captioner train --out "$WORK/captioner" --max-steps 20 --minutes 0 --games 4 --threads 1 > "$WORK/captioner-train.log" 2>&1
write_config() {  # file run-name ca cert key [tls-extra]
  cat > "$1" <<YAML
run: {name: $2, dir: $WORK/runs, seed: 7, auth_token: "tls-test-token"}
tls: {ca_file: $3, cert_file: $4, key_file: $5, mutual: true${6:-}}
policy: {base: $WORK/policy, perception: caption, temperature: 0.7}
captioner: {model: $WORK/captioner, port: 50571}
learner: {port: 50570, updates: 4, lockstep: true, episodes_per_update: 4, max_policy_lag: 0}
ppo: {epochs: 1, minibatch_size: 32}
actors: {count: 2, envs_per_actor: 2}
env: {episode_cap: 12}
YAML
}
# One certificate for the run's processes on this host: servers present it and, under mutual
# TLS, clients too, so it allows both uses.
make_cert "$P" run ca "DNS:localhost,IP:127.0.0.1" serverAuth,clientAuth
make_cert "$P" actor-0 ca "DNS:actor-0.viper" clientAuth
# The check learner binds actor ids to client certificates.
write_config "$WORK/check.yaml" tls-check "$P/ca.pem" "$P/run.pem" "$P/run.key" ", bind_actor_ids: true"
write_config "$WORK/impostor.yaml" tls-check "$P/ca.pem" "$P/actor-0.pem" "$P/actor-0.key"
write_config "$WORK/run.yaml" tls "$P/ca.pem" "$P/run.pem" "$P/run.key"
write_config "$WORK/bad-actor.yaml" tls-check "$P/other-ca.pem" "$P/run.pem" "$P/run.key"

# The learner and the captioner on their own first (no actors, so they wait), for the refusals.
"$VIPER" learner ppo --config "$WORK/check.yaml" --rank 0 > "$WORK/check-learner.log" 2>&1 &
PIDS+=($!)
"$VIPER" captioner serve --model "$WORK/captioner" --port 50571 --metrics-address "" --auth-token-file "$WORK/token" \
  --tls-ca-file "$P/ca.pem" --tls-cert-file "$P/run.pem" --tls-key-file "$P/run.key" --tls-mutual > "$WORK/check-captioner.log" 2>&1 &
PIDS+=($!)
for service in learner:50570 captioner:50571; do
  for _ in $(seq 1 600); do
    "$VIPER" health --service "${service%%:*}" --target "127.0.0.1:${service##*:}" --config "$WORK/check.yaml" \
      > "$WORK/${service%%:*}-health.json" 2> /dev/null && break
    sleep 0.2
  done
  say "${service%%:*} health over mutual TLS: $(cat "$WORK/${service%%:*}-health.json")"
  grep -q '"serving":true' "$WORK/${service%%:*}-health.json" || { say "FAIL: ${service%%:*} did not answer over mutual TLS"; FAILURES=$((FAILURES + 1)); }
done
refused_service() {  # service target expected args...
  local service=$1 target=$2 expected=$3; shift 3
  local out
  if out=$("$VIPER" health --service "$service" --target "$target" "$@" 2>&1) || [[ "$out" != *"$expected"* ]]; then
    say "FAIL $service refusal: $out"; FAILURES=$((FAILURES + 1)); return
  fi
  say "refused ($service, $expected): $out"
}
refused_service learner 127.0.0.1:50570 "speaks TLS" --auth-token-file "$WORK/token"
refused_service captioner 127.0.0.1:50571 "requires a client certificate" --auth-token-file "$WORK/token" --tls-ca-file "$P/ca.pem"
refused_service captioner 127.0.0.1:50571 "is not signed by the CA" --auth-token-file "$WORK/token" \
  --tls-ca-file "$P/other-ca.pem" --tls-cert-file "$P/run.pem" --tls-key-file "$P/run.key"
# An actor whose CA is wrong stops at once and says why (instead of retrying for minutes).
if out=$(timeout 120 "$VIPER" actor --config "$WORK/bad-actor.yaml" --index 1 2>&1); then
  say "FAIL: an actor with another CA ran"; FAILURES=$((FAILURES + 1))
elif [[ "$out" != *"is not signed by the CA in tls.ca_file"* ]]; then
  say "FAIL: the actor with another CA did not say why: $(echo "$out" | tail -n 3)"; FAILURES=$((FAILURES + 1))
else
  say "refused (actor with another CA): $(echo "$out" | grep -m1 "TLS to")"
fi
# Actor 1 with actor 0's certificate: the learner refuses its weight stream and its episodes.
"$VIPER" actor --config "$WORK/impostor.yaml" --index 1 > "$WORK/impostor.log" 2>&1 &
IMPOSTOR=$!
PIDS+=($IMPOSTOR)
for _ in $(seq 1 600); do grep -q "does not name actor-1" "$WORK/impostor.log" && break; sleep 0.2; done
kill "$IMPOSTOR" 2> /dev/null || true
if line=$(grep -m1 "does not name actor-1" "$WORK/impostor.log"); then
  say "refused (actor-1 with actor-0's certificate): $line"
else
  say "FAIL: actor-1 with actor-0's certificate was not refused: $(tail -n 3 "$WORK/impostor.log")"; FAILURES=$((FAILURES + 1))
fi
# ... and its episodes: one SubmitEpisodes call as actor-1 with actor-0's certificate (a Python
# gRPC client, from the ALFWorld venv's grpcio).
out=$("$REPO/.venv-alfworld/bin/python" "$REPO/tests/deploy/submit_as.py" "$REPO/proto/learner.proto" 127.0.0.1:50570 \
  "$P/ca.pem" "$P/actor-0.pem" "$P/actor-0.key" tls-test-token actor-1 2>&1 | tail -n 1)
if [[ "$out" == "PERMISSION_DENIED the client certificate does not name actor-1 (it names actor-0, actor-0.viper)"* ]]; then
  say "refused (SubmitEpisodes as actor-1 with actor-0's certificate): $out"
else
  say "FAIL: SubmitEpisodes as actor-1 with actor-0's certificate: $out"; FAILURES=$((FAILURES + 1))
fi

cleanup
PIDS=()
# Nothing the impostor sent was stored.
"$VIPER" learner audit --run "$WORK/runs/tls-check" > "$WORK/check-audit.json"
python3 -c 'import json,sys; a=json.load(open(sys.argv[1])); sys.exit(0 if a["acknowledged"] == 0 else 1)' "$WORK/check-audit.json" ||
  { say "FAIL: the check learner stored episodes: $(cat "$WORK/check-audit.json")"; FAILURES=$((FAILURES + 1)); }

# --- the run under mutual TLS, through the launcher (it passes the TLS files to the captioner).
"$VIPER" cluster --config "$WORK/run.yaml" > "$WORK/cluster.out" 2>&1 &
CLUSTER=$!
PIDS+=($CLUSTER)
( sleep 600; kill -TERM "$CLUSTER" ) > /dev/null 2>&1 & WATCHDOG=$!
wait "$CLUSTER" || { say "the TLS run failed"; tail -n 20 "$WORK/cluster.out"; exit 1; }
pkill -P "$WATCHDOG" 2> /dev/null || true
kill "$WATCHDOG" 2> /dev/null || true
grep -h "learner: TLS on\|captioner: TLS on" "$WORK/runs/tls/logs/"*.log | head -n 2
grep -q "^update 4/4" "$WORK/runs/tls/logs/learner-0.log" || { say "the TLS run did not finish its 4 updates"; exit 1; }
"$VIPER" learner audit --run "$WORK/runs/tls" | tee "$WORK/audit.json"
python3 - "$WORK/audit.json" <<'PY'
import json, sys
a = json.load(open(sys.argv[1]))
assert a["handed_out_twice"] == 0 and a["unknown"] == 0, a
assert a["used"] == 16, a  # 4 updates x 4 episodes, lockstep
assert a["used"] + a["stale"] + a["lost_version"] + a["pending"] == a["acknowledged"], a
print("tls_test: the mutual-TLS run's audit is exact:", a)
PY
[ "$FAILURES" -eq 0 ] || { say "$FAILURES check(s) failed"; exit 1; }
say "all TLS checks passed"
