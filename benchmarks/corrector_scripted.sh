#!/usr/bin/env bash
# The corrector on a scripted base (issue: "the corrector earns its place"), in minutes: the 1 Hz
# chunk policy `scripted:privileged` (the force-feedback expert run open loop for a second, which
# jams Pivot) with and without a learned corrector, on held-out seeds, nominal and perturbed.
#
#   round 1   the recovering operator's interventions on the base alone (20 nominal + 20
#             perturbed per task, seeds 500000..), a corrector trained on them (its own force
#             encoder: the base has none), evaluated at 10 / 30 / 120 Hz
#   round 2   interventions with round 1's corrector in the loop (seeds 500040..), a corrector
#             trained on both rounds, evaluated at 10 Hz
#   operator  what the operator itself achieves on the same held-out seeds
#
#   OUT=runs/scripted_corrector bash benchmarks/corrector_scripted.sh      # about 15 min on 2 cores
#   python benchmarks/summarize_evals.py runs/scripted_corrector/eval      # the table
# Every step resumes (collection and evaluation skip finished episodes; training its checkpoint).
set -euo pipefail
OUT=${OUT:-runs/scripted_corrector}
EPOCHS=${EPOCHS:-20}
TRIALS=${TRIALS:-20}
BASE=scripted:privileged
mkdir -p "$OUT/eval"
collect() { fawam collect --interventions --policy "$BASE" --preset small --workers 2 --no-progress "$@" | tail -4; }
train() { local name=$1; shift
  fawam train --stage residual --preset small --out "$OUT" --run-name "$name" --epochs "$EPOCHS" \
    --ckpt-every-epochs 10 --eval-every-epochs 5 --no-progress "$@" | tail -2; }
ev() { local name=$1; shift
  fawam eval --policy "$BASE" --trials "$TRIALS" --workers 2 --no-progress --out "$OUT/eval/$name" "$@" | tail -7; }

python benchmarks/bench_operator.py --policy "$BASE" --episodes "$TRIALS" --first-seed 1000000 --json "$OUT/operator_nominal.json"
python benchmarks/bench_operator.py --policy "$BASE" --episodes "$TRIALS" --first-seed 1000000 --perturbation --json "$OUT/operator_perturbed.json"
ev base
ev base_perturbed --perturbation
collect --intervention-root "$OUT/interventions_r1"
train residual_r1 --intervention-data "$OUT/interventions_r1"
for hz in 10 30 120; do
  ev "r1_${hz}hz" --corrector "$OUT/residual_r1/final" --corrector-hz "$hz"
  ev "r1_${hz}hz_perturbed" --corrector "$OUT/residual_r1/final" --corrector-hz "$hz" --perturbation
done
collect --intervention-root "$OUT/interventions_r2" --first-seed 500040 --corrector "$OUT/residual_r1/final"
train residual_r2 --intervention-data "$OUT/interventions_r1" "$OUT/interventions_r2"
ev r2_10hz --corrector "$OUT/residual_r2/final"
ev r2_10hz_perturbed --corrector "$OUT/residual_r2/final" --perturbation
