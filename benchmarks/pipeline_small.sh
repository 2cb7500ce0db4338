#!/usr/bin/env bash
# The whole `small` pipeline on 2 CPU cores, one step after the other, each resumable (a rerun
# skips what is finished): demonstrations, stages 0-2, the base policy's closed-loop evaluation,
# interventions on that trained base policy, stage 3, the full policy's evaluation. Wall time per
# step goes to $OUT/pipeline_timing.txt.
#
#   MODE=noisy_force nohup bash benchmarks/pipeline_small.sh > runs/pipeline_small.log 2>&1 &
set -euo pipefail
MODE=${MODE:-privileged}                 # the demonstrating expert (fawam collect --mode)
OUT=${OUT:-runs/small_$MODE}
DATA=${DATA:-data/demos_$MODE}
INT=${INT:-data/interventions_$MODE}
TRIALS=${TRIALS:-10}
mkdir -p "$OUT"
step() {
  local name=$1; shift
  local t0; t0=$(date +%s)
  "$@"
  echo "$name wall_s $(( $(date +%s) - t0 )) load_avg $(cut -d' ' -f1-3 /proc/loadavg) $(date -u +%FT%TZ)" \
    | tee -a "$OUT/pipeline_timing.txt"
}
step collect fawam collect --preset small --mode "$MODE" --root "$DATA" --workers 2 --no-progress
step train_0_2 env OUT="$OUT" DATA="$DATA" bash benchmarks/train_small.sh
step eval_base fawam eval --policy "$OUT/action/final" --trials "$TRIALS" --workers 2 --videos 1 \
  --out "$OUT/eval_base" --no-progress
step interventions fawam collect --interventions --policy "$OUT/action/final" --preset small \
  --intervention-root "$INT" --workers 2 --no-progress
step train_3 fawam train --stage residual --preset small --out "$OUT" --intervention-data "$INT" \
  --force-encoder "$OUT/action/final" --no-progress
step eval_full fawam eval --policy "$OUT/action/final" --corrector "$OUT/residual/final" --trials "$TRIALS" \
  --workers 2 --videos 1 --out "$OUT/eval_full" --no-progress
