#!/usr/bin/env bash
# scripts/check_layering.py on a copy of the sources with violations planted one at a time: each
# must fail the check with a message naming the file and the rule; the unchanged copy must pass.
set -euo pipefail
SRC="$1"
WORK=$(mktemp -d)
trap 'rm -rf "$WORK"' EXIT
copy() {  # the sources, CMakeLists.txt files and README.md: all the check reads
  rm -rf "$WORK/tree" && mkdir -p "$WORK/tree"
  (cd "$SRC" && find . \( -name build -o -name .git -o -name .venv -o -name runs \) -prune -o \
     \( -name '*.h' -o -name '*.cc' -o -name CMakeLists.txt -o -name README.md \) -type f -print0 |
     xargs -0 cp --parents -t "$WORK/tree")
}
expect_fail() {  # name, expected message fragment
  if out=$(python3 "$SRC/scripts/check_layering.py" "$WORK/tree" 2>&1); then
    echo "FAIL: $1: the check passed"; echo "$out"; exit 1
  fi
  grep -qF -- "$2" <<<"$out" || { echo "FAIL: $1: expected '$2' in:"; echo "$out"; exit 1; }
  echo "ok: $1 -> $(grep -F -- "$2" <<<"$out" | head -1)"
}

copy
python3 "$SRC/scripts/check_layering.py" "$WORK/tree" >/dev/null || { echo "FAIL: the unchanged copy fails"; exit 1; }
echo "ok: the unchanged copy passes"

# An include that points up: the environment engine reaching into the learner's PPO.
sed -i '0,/^#include "/s//#include "learner\/ppo.h"\n#include "/' "$WORK/tree/env/game.cc"
expect_fail "env includes learner" "env/game.cc:"
expect_fail "env includes learner (rule)" "may include only modules below it, and learner is on layer"

# An include sideways, within one layer: the actor reaching into the learner.
copy
sed -i '0,/^#include "/s//#include "learner\/checkpoint.h"\n#include "/' "$WORK/tree/actor/actor_process.cc"
expect_fail "actor includes learner" "actor/actor_process.cc:"

# A folder of sources that is no module.
copy
mkdir -p "$WORK/tree/models/extra" && echo '#pragma once' > "$WORK/tree/models/extra/x.h"
expect_fail "folder outside the layering" "models/extra/: holds C++ sources but is not a module"

# A namespace that does not match the folder.
copy
sed -i 's/^namespace viper::env {/namespace viper::world {/' "$WORK/tree/env/game.cc"
expect_fail "namespace mismatch" "namespace viper::world; module env uses viper::env"

# A module whose CMakeLists.txt declares a differently named target.
copy
sed -i 's/add_library(viper_protocol /add_library(viper_wire /' "$WORK/tree/protocol/CMakeLists.txt"
expect_fail "target name" "protocol/CMakeLists.txt: does not declare the module's target viper_protocol"
echo "planted_violation_test: all planted violations caught"
