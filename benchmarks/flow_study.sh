#!/bin/bash
# Accuracy study: MA with DIS flow vs MA with the generator's ground-truth (oracle) flow vs N-MA,
# each trained for the same 3 epochs from one shared single-frame stage, evaluated on the test split.
#
#   bash benchmarks/flow_study.sh [SEED ...]        (default: seeds 0 1; ~8 min a seed on 2 cores)
#
# Results go to runs/flowstudy/ (ARM-sSEED/eval/report.md, metrics.json); the recorded table is in
# benchmarks/results/training.md ("DIS vs oracle flow"). The per-sample loader (data.cache=false)
# is used by every arm, so that the oracle arm reads ground-truth flow cropped through each sample's
# augmented affine; the same epochs give every arm the same optimiser steps.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${BIN:-.venv/bin}
OUT=${OUT:-runs/flowstudy}
DATA=$OUT/data
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-2}
seeds=("$@")
[ ${#seeds[@]} -gt 0 ] || seeds=(0 1)

[ -f "$DATA/dataset.json" ] || "$BIN/spacepose" generate --out "$DATA" --sequences 500 --frames 16 --size 256x192 \
    --seed 3 --shares 84/8/8 --rotation-rate 6,20 --extras flow --no-progress
[ -f "$OUT/nma/best.pt" ] || "$BIN/spacepose" train --config cpu --data "$DATA" --out "$OUT/nma" \
    model.motion_aware=false train.warm_start=0 train.max_minutes=3 > "$OUT/nma.log" 2>&1

for seed in "${seeds[@]}"; do
  common=(train.warm_start=0 "train.init_from=$OUT/nma/best.pt" train.lr=1e-3 train.warmup_steps=20
          data.cache=false train.epochs=3 train.max_minutes=0 "train.seed=$seed" train.val_every=3)
  for arm in dis oracle nma-cont; do
    case $arm in
      dis) extra=() ;;
      oracle) extra=(model.flow.model=oracle) ;;
      nma-cont) extra=(model.motion_aware=false) ;;
    esac
    run=$OUT/$arm-s$seed
    [ -f "$run/best.pt" ] || "$BIN/spacepose" train --config cpu --data "$DATA" --out "$run" "${common[@]}" "${extra[@]}" > "$run.log" 2>&1
    "$BIN/spacepose" evaluate --checkpoint "$run" --data "$DATA" --split test --out "$run/eval" --overlays 0 --device cpu \
        2>&1 | tail -4 | tee "$run.eval.txt"
  done
done
