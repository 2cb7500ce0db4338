#!/usr/bin/env bash
# The budget study (docs/results/budget_v1): held-out closed-loop success of FAWAM w/o Res and the
# pi0.5-style VLA against training compute, for one model shape along its step axis. One 9000-step
# run per row keeps a checkpoint every 1500 steps; under the constant schedule the checkpoint at
# step k is the k-step run itself (fawam.presets.RESUMABLE_CHANGES), so each is evaluated as the
# recipe "k steps". Resumable: every command skips or continues what is done.
#
#   benchmarks/budget_study.sh <preset> <out> [steps ...]     # default steps: 3000 6000 9000
#   e.g. benchmarks/budget_study.sh compact runs/budget 3000 6000 9000
set -euo pipefail
preset=${1:?preset}; out=${2:?out}; shift 2
evals=("${@:-3000 6000 9000}"); evals=(${evals[@]})
data=$out/data/demos_noisy_force
runs=$out/runs_$preset
export MUJOCO_GL=${MUJOCO_GL:-egl} LP_NUM_THREADS=0
[ -d "$data" ] || fawam reproduce --preset "$preset" --only collect --out "$out" --no-progress
last=${evals[-1]}
train() { /usr/bin/time -f "wall_s %e" fawam train --preset "$preset" --data "$data" --out "$runs" --no-progress "$@"; }
[ -d "$runs/ae/final" ] || [ -d "$out/runs_shared_ae" ] || train --stage ae
[ -d "$runs/video/final" ] || train --stage video
[ -d "$runs/action/final" ] || train --stage action --steps "$last" --ckpt-every 1500 --keep-checkpoints 20 --eval-every 0
[ -d "$runs/vla_none/final" ] || train --stage vla --vla-force none --steps "$last" --ckpt-every 1500 \
    --keep-checkpoints 20 --eval-every 0
for k in "${evals[@]}"; do
  for run in action vla_none; do
    ck=$runs/$run/checkpoints/$(printf "step_%07d" "$k")
    [ "$k" = "$last" ] && ck=$runs/$run/final
    fawam eval --policy "$ck" --trials 20 --workers 2 --no-progress --out "$out/eval_${preset}/${run}_${k}"
  done
done
