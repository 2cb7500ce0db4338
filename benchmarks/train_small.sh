#!/usr/bin/env bash
# The `small` reproduction of stages 0-2 on the collected demonstrations, one stage after the other,
# with two DDP processes of one thread each (gloo; the machine's two cores are shared, and one
# thread per process measured faster than two threads in one process under that sharing).
# Re-running the script resumes: a finished stage is skipped, a killed one continues from its
# last checkpoint. Wall time per stage goes to $OUT/timing.txt.
#
#   nohup bash benchmarks/train_small.sh > runs/train_small.log 2>&1 &
set -euo pipefail
OUT=${OUT:-runs/small}
DATA=${DATA:-data/demos}
NPROC=${NPROC:-2}
mkdir -p "$OUT"
if [ "$NPROC" -gt 1 ]; then
  LAUNCH=(accelerate launch --multi_gpu --num_processes "$NPROC" --num_machines 1 --mixed_precision no
          --dynamo_backend no --main_process_port "${PORT:-29650}" -m fawam train)
else
  LAUNCH=(python -m fawam train)
fi
for stage in ae video action; do
  t0=$(date +%s)
  "${LAUNCH[@]}" --stage "$stage" --preset small --data "$DATA" --out "$OUT" --threads 1
  echo "stage $stage wall_s $(( $(date +%s) - t0 )) nproc $NPROC load_avg $(cut -d' ' -f1-3 /proc/loadavg) $(date -u +%FT%TZ)" | tee -a "$OUT/timing.txt"
done
