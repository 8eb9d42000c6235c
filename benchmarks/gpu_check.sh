#!/usr/bin/env bash
# The GPU check: the paper preset end to end on one GPU (benchmarks/gpu_paper.py), about 5 minutes
# on an H100-class card:
#   data      a synthetic dataset (30 sequences x 240 frames at 512x384; plain frames where the
#             renderer cannot start);
#   train     200 steps of ViT-B/16 + RAFT-Large at batch 128 in bf16, the last step validating;
#   evaluate  best.pt on the test split; export to ONNX and evaluate that; forward latency at
#             batch 1 and 32.
# Weights are random (the numbers are then speed and memory only) unless ENCODER_WEIGHTS and
# FLOW_WEIGHTS name them as model.encoder.weights / model.flow.weights take them: files, or
# hub:vit_base_patch16_224.augreg_in21k_ft_in1k and hub where the hubs can be reached.
# Results: $OUT (default benchmarks/results/gpu/)/gpu_check.json (device, per stage wall time and
# peak memory, training samples/s, metrics, latencies) and gpu.txt (nvidia-smi); the run's data and
# checkpoints stay in $WORK (default a new temporary folder). Copy the numbers into
# benchmarks/results/training.md and inference.md with the card's name.
#
#   benchmarks/gpu_check.sh                      # on a GPU machine
#   benchmarks/gpu_check.sh --with-benchmarks    # also bench_training.py and bench_inference.py (~3 min more)
#   benchmarks/gpu_check.sh --cpu-smoke          # the same stages on the CPU at a tiny size (< 1 min)
# SPACEPOSE_CPU_SMOKE=1 does what --cpu-smoke does.
set -euo pipefail
cd "$(dirname "$0")/.."

smoke="${SPACEPOSE_CPU_SMOKE:-0}"
extras=0
for arg in "$@"; do
    case "$arg" in
        --cpu-smoke) smoke=1 ;;
        --with-benchmarks) extras=1 ;;
        *) echo "gpu_check.sh: unknown argument $arg (expected --cpu-smoke or --with-benchmarks)" >&2; exit 2 ;;
    esac
done

python="${PYTHON:-python}"
if [ -x .venv/bin/python ]; then python=.venv/bin/python; fi
# Use the checkout's sources whether or not the package is installed (an offline machine may have
# every dependency but no way to run pip install).
export PYTHONPATH="$PWD/src${PYTHONPATH:+:$PYTHONPATH}"

if [ "$smoke" = 1 ]; then
    out="${OUT:-$(mktemp -d)}/gpu-check-smoke"
    OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}" "$python" benchmarks/gpu_paper.py --out "$out" --cpu-smoke
    echo "gpu_check.sh: CPU smoke run passed; results in $out/gpu_check.json"
    exit 0
fi

out="${OUT:-benchmarks/results/gpu}"
mkdir -p "$out"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee "$out/gpu.txt"
# The run's data and checkpoints (a few GB) go to a scratch folder; only the record is kept.
work="${WORK:-$(mktemp -d)}/paper-run"
"$python" benchmarks/gpu_paper.py --out "$work"
cp "$work/gpu_check.json" "$out/gpu_check.json"
if [ "$extras" = 1 ]; then
    # Flow live against cached, MA against N-MA, on random triplets (no loader in the measurement).
    "$python" benchmarks/bench_training.py --preset paper --batch 128 --steps 50 --device cuda --amp bf16 --threads 8 \
        --out "$out/training.jsonl"
    "$python" benchmarks/bench_training.py --preset paper --batch 128 --steps 50 --device cuda --amp bf16 --threads 8 \
        --out "$out/training.jsonl" model.motion_aware=false
    "$python" benchmarks/bench_inference.py --presets paper --batches 1 32 --device cuda --amp bf16 --repeats 10 \
        --threads 8 --out "$out/inference.json"
fi
echo "gpu_check.sh: done; results in $out/gpu_check.json"
