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
# Accepted: the random agent on two games with the flags above at good values.
if out=$(timeout 60 "$VIPER" eval --agents random --max-games 2 --temperature 0.5 --sample-seed 3 --json 2>&1) &&
   grep -q '"random"' <<<"$out"; then
  echo "ok: good flags accepted"
else
  echo "FAIL: good flags refused: $out"; fails=$((fails + 1))
fi
[ $fails -eq 0 ] && echo "flag_errors_test: all passed" || { echo "flag_errors_test: $fails failed"; exit 1; }
