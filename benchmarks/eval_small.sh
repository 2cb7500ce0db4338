#!/usr/bin/env bash
# The closed-loop rows of the `small` pipeline beyond its two headline evaluations
# (benchmarks/pipeline_small.sh runs eval_base and eval_full): latency-aware, the paper's
# perturbations (5 trials per task), and the reported runtime variants (chunks faded in over 6
# steps; replanning every 0.5 s). Each row resumes (fawam eval skips finished episodes).
#
#   OUT=runs/small_noisy_force bash benchmarks/eval_small.sh
set -euo pipefail
OUT=${OUT:-runs/small_noisy_force}
TRIALS=${TRIALS:-20}
BASE=(--policy "$OUT/action/final")
FULL=(--policy "$OUT/action/final" --corrector "$OUT/residual/final")
ev() {
  local name=$1; shift
  local t0; t0=$(date +%s)
  fawam eval "$@" --workers 2 --no-progress --out "$OUT/$name" | tail -6
  echo "$name wall_s $(( $(date +%s) - t0 )) $(date -u +%FT%TZ)" | tee -a "$OUT/eval_timing.txt"
}
ev eval_full_latency "${FULL[@]}" --trials "$TRIALS" --latency-aware
ev eval_base_perturb "${BASE[@]}" --trials 5 --perturbation
ev eval_full_perturb "${FULL[@]}" --trials 5 --perturbation
ev eval_base_blend6 "${BASE[@]}" --trials "$TRIALS" --splice-blend-steps 6
ev eval_full_blend6 "${FULL[@]}" --trials "$TRIALS" --splice-blend-steps 6
ev eval_base_p05 "${BASE[@]}" --trials "$TRIALS" --chunk-period-s 0.5
ev eval_full_p05 "${FULL[@]}" --trials "$TRIALS" --chunk-period-s 0.5
