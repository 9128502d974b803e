#!/usr/bin/env bash
# Shows that the reference tests catch real mistakes: breaks RoPE, the LoRA scaling and the sliding
# window in the source on purpose, one at a time, rebuilds hf_reference_test, runs it, and restores
# the source (also on Ctrl-C). Each mutation must make the tests fail; the script exits 1 if one
# does not. Needs a configured build/ and build/hf_reference (scripts/test.sh makes both).
# Usage: tools/hf-reference/mutation_check.sh      (~2 minutes a mutation on 2 cores)
set -uo pipefail
cd "$(dirname "$0")/../.."

# name | file | sed expression | what it breaks
mutations=(
  "rope_rotation|models/lm/rope.cc|s/torch::cat({-x2, x1}, -1)/torch::cat({x2, -x1}, -1)/|rotate-half sign flipped"
  "rope_llama3_band|models/lm/rope.cc|s/if (wavelen > low_wavelen)/if (wavelen > 2 * low_wavelen)/|llama3 scaling band edge doubled"
  "lora_scaling|models/lm/lora.cc|s#: alpha / r; }#: alpha / (2.0 * r); }#|LoRA scaling alpha/(2r) instead of alpha/r"
  "sliding_window|models/lm/llama.cc|s/< \*config_.sliding_window/<= *config_.sliding_window/g|window one token wider"
)

restore() {
  for m in "${mutations[@]}"; do
    IFS='|' read -r _ file _ _ <<<"$m"
    if [ -f "$file.mutation-backup" ]; then
      mv "$file.mutation-backup" "$file"
      touch "$file"  # newer than the mutant's object, so the build recompiles it
    fi
  done
}
trap restore EXIT INT TERM

export VIPER_SOURCE_DIR="$PWD" VIPER_HF_REFERENCE="$PWD/build/hf_reference"
caught=0
printf '%-18s %-45s %s\n' mutation "what it breaks" "failing tests"
for m in "${mutations[@]}"; do
  IFS='|' read -r name file expr what <<<"$m"
  cp "$file" "$file.mutation-backup"
  sed -i "$expr" "$file"
  if cmp -s "$file" "$file.mutation-backup"; then
    echo "mutation_check: $name did not change $file (the source moved on; update the expression)" >&2
    restore
    exit 2
  fi
  if ! cmake --build build --target hf_reference_test >/tmp/mutation_$name.build.log 2>&1; then
    echo "mutation_check: $name does not build (see /tmp/mutation_$name.build.log)" >&2
    restore
    exit 2
  fi
  build/tests/models/hf_reference_test >/tmp/mutation_$name.log 2>&1
  failed=$(grep -E '^\[  FAILED  \] [A-Za-z]' /tmp/mutation_$name.log | grep -v 'listed below' |
           sed 's/\[  FAILED  \] //; s/ (.*//; s/, where.*//' | sort -u | tr '\n' ' ')
  printf '%-18s %-45s %s\n' "$name" "$what" "${failed:-NONE}"
  [ -n "$failed" ] && caught=$((caught + 1))
  mv "$file.mutation-backup" "$file"
  touch "$file"
done
restore
cmake --build build >/dev/null 2>&1
echo "mutation_check: $caught of ${#mutations[@]} mutations caught"
[ "$caught" -eq "${#mutations[@]}" ]
