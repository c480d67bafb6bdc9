#!/usr/bin/env bash
# The paper recipe (resnet50, 512x512, 512 lines, batch 48, all five losses on all 6 decoder
# layers) in bf16 autocast on one GPU: the training step alone, the data loader alone, and
# `ctrlc train` with loading. Target: >= 400 images/s for the step on one H100.
#
#   bash bench/gpu_train.sh                    # from the repository root, on a machine with a GPU
#   WORKERS=14 bash bench/gpu_train.sh --data list:/data/gsv/gsv_train.csv:1
#
# Prints the machine, the command and a table; paste it into docs/BENCHMARKS.md with the GPU's name.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-$PWD/.venv/bin/python}
WORKERS=${WORKERS:-$(( $(nproc) > 2 ? $(nproc) - 2 : 1 ))}
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader || true
cd bench
"$PY" bench_train.py --config paper --device cuda --precision bf16 --workers "$WORKERS" --steps 30 --warmup 5 \
    --set model.channels_last=true --set threads=4 "${@:---data=synthetic:1}"
