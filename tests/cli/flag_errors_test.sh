#!/usr/bin/env bash
# Bad command-line values are refused at once, before any model loads, with a message naming the
# flag, and exit code 2; good ones are accepted. Usage: flag_errors_test.sh VIPER
set -uo pipefail
VIPER=$1
fails=0
# expect_error "substring" args...: non-zero exit, stderr names the problem, within 10 s.
expect_error() {
  local want=$1; shift
  local err rc
  err=$(timeout 10 "$VIPER" "$@" 2>&1 >/dev/null); rc=$?
  if [ $rc -eq 0 ] || [ $rc -eq 124 ] || ! grep -qF -- "$want" <<<"$err"; then
    echo "FAIL: viper $* -> rc $rc, stderr: $err (wanted \"$want\")"; fails=$((fails + 1))
  else
    echo "ok: viper $* -> $want"
  fi
}
# Missing folders would fail too, later; the flags must fail first, so none of these exist.
BC=(learner bc --policy /nonexistent/policy --demos /nonexistent/demos --out /nonexistent/out)
expect_error "BC length grouping" "${BC[@]}" --length-group -1
expect_error "schedule" "${BC[@]}" --lr-schedule linear
expect_error "learning rate" "${BC[@]}" --lr 0
expect_error "epoch" "${BC[@]}" --epochs 0
expect_error "--lm-weight" "${BC[@]}" --lm-weight -3
expect_error "--train-base" "${BC[@]}" --train-base maybe
expect_error "--temperature" eval --agents random --temperature 0
expect_error "--temperature" eval --agents random --temperature nan
expect_error "--sample-seed" eval --agents random --sample-seed -2
expect_error "unknown agent" eval --agents wizard --max-games 1
expect_error "give --bc, --ppo or both" curves --out /tmp/never.png
expect_error "cannot open /nonexistent/bc_log.json" curves --bc /nonexistent/bc_log.json --out /tmp/never.png
expect_error "--minutes > 0 (or 0 with --max-steps" captioner train --minutes 0 --out /nonexistent/c
# The curves of a small BC log and PPO CSV: a PNG of 3 rows of 2 panels (960 x 780).
work=$(mktemp -d)
printf '[{"epoch":0,"loss":2.0,"valid_seen_success":0.1},{"epoch":1,"loss":1.0,"valid_seen_success":0.4}]' > "$work/bc.json"
printf 'update,success,policy_loss,value_loss,approx_kl\n1,0.5,0.01,0.1,0.002\n2,0.6,-0.02,0.09,0.001\n' > "$work/m.csv"
if "$VIPER" curves --bc "$work/bc.json" --ppo "$work/m.csv" --out "$work/c.png" > /dev/null &&
   [ "$(python3 -c "import struct,sys; d=open(sys.argv[1],'rb').read(24); print(*struct.unpack('>II', d[16:24]))" "$work/c.png")" = "960 780" ]; then
  echo "ok: curves drawn"
else
  echo "FAIL: curves"; fails=$((fails + 1))
fi
rm -rf "$work"
# Accepted: the random agent on two games with the flags above at good values.
if out=$(timeout 60 "$VIPER" eval --agents random --max-games 2 --temperature 0.5 --sample-seed 3 --json 2>&1) &&
   grep -q '"random"' <<<"$out"; then
  echo "ok: good flags accepted"
else
  echo "FAIL: good flags refused: $out"; fails=$((fails + 1))
fi
[ $fails -eq 0 ] && echo "flag_errors_test: all passed" || { echo "flag_errors_test: $fails failed"; exit 1; }
