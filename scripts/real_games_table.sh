#!/usr/bin/env bash
# Table-1 rows on real ALFWorld games (valid_seen, played by the built-in engine's reading of the
# game files, which matches ALFWorld's engine step for step) next to the same policies on the
# built-in valid_unseen: expert, random, text oracle, BC and BC+PPO. ALFWorld's own engine gives
# the expert (its handcoded one) and random rows through `--env-backend alfworld` (slow: ~10
# steps/s); see README "Real ALFWorld games".
#   scripts/real_games_table.sh ALFWORLD_DATA [BC_CHECKPOINT] [PPO_CHECKPOINT] [CAPTIONER]
set -euo pipefail
cd "$(dirname "$0")/.."
DATA="${1:?usage: real_games_table.sh ALFWORLD_DATA [BC] [PPO] [CAPTIONER]}"
BC="${2:-runs/quickstart/bc/best}"
PPO="${3:-$(ls -d runs/quickstart-ppo/checkpoints/ckpt-* | tail -1)}"
CAPTIONER="${4:-runs/captioner}"
VIPER=${VIPER:-build/cli/viper}
CAP=50  # ALFWorld's evaluation budget
for source in real builtin; do
  if [ $source = real ]; then where=(--split valid_seen --env-data "$DATA"); else where=(--split valid_unseen); fi
  echo "== $source (${where[*]}), episode cap $CAP"
  $VIPER eval --agents expert,random "${where[@]}" --episode-cap $CAP 2>/dev/null | sed -n '2,4p'
  for ckpt in "BC:$BC" "BC+PPO:$PPO"; do
    name="${ckpt%%:*}"; path="${ckpt#*:}"
    $VIPER eval --agents oracle,policy --checkpoint "$path" --name "$name" --captioner "$CAPTIONER" \
      "${where[@]}" --episode-cap $CAP 2>/dev/null | sed -n '3,4p'
  done
done
