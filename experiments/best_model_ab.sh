#!/usr/bin/env bash
# Best model vs final parameters of one Hybrid LMC training (CPU `fast` preset, velocity,
# case 1, 100,000 env steps), each scored on Task 2 cases 1-3 with 5 trials, beside the
# LQR on the same trials; only the public CLI is used. Writes WORK/eval_*.json.
#   bash experiments/best_model_ab.sh [WORK]     (default /tmp/best_ab; ~40 min on 2 cores)
set -euo pipefail
W=${1:-/tmp/best_ab}
H="${HLMC:-hlmc}"
[ -f "$W/policy.npz" ] || $H train --method hybrid_lmc --task velocity --steps 100000 --out "$W" --no-progress
$H export "$W" --out "$W/best.npz"
$H export "$W" --out "$W/final.npz" --select final
$H info "$W/best.npz" --json > "$W/best_info.json"
for c in case1 case2 case3; do
  for p in best final; do
    $H eval --policy "$W/$p.npz" --task velocity --case $c --trials 5 --json > "$W/eval_${p}_$c.json"
  done
  $H eval --method lqr --task velocity --case $c --trials 5 --json > "$W/eval_lqr_$c.json"
done
echo "wrote $W/eval_*.json"
