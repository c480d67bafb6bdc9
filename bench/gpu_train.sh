#!/usr/bin/env bash
# One GPU, one script, within 10 minutes (issue 24):
#   1. throughput of the paper recipe (resnet50, 512x512, 512 lines, batch 48, all five losses on all
#      6 decoder layers) in bf16: the training step alone and the data loader alone on this
#      machine's cores. Target: >= 400 images/s for the step on one H100.
#   2. a network that can ship (cpu-small with layer4 dilated: a 16x16 attention grid, 25 MB in
#      fp16) trained for TRAIN_MINUTES in bf16, on synthetic scenes and crops of the training
#      panoramas (the hash split holds the others out). TRAIN_FROM=scratch (default): a random
#      init with trained batch norms and stem (--backbone-norm batch --train-stem true), the
#      recipe that caught up with the shipped network in 109 CPU minutes where fine-tunes of it
#      gained nothing (docs/BENCHMARKS.md, issue 24's seventh phase); TRAIN_FROM=shipped: a
#      fine-tune of the shipped weights;
#   3. evaluated against the shipped weights on crops of panoramas that neither trained on
#      (bench/eval_finetune.py: horizon AUC, its paired change, up and FoV errors);
#   4. exported with its model card to OUT/ctrlc-gpu.pth (fp16). Copy it and its card to weights/
#      only if step 3 shows it ahead of the shipped file.
#
#   bash bench/gpu_train.sh                                   # from the repository root, with a GPU
#   TRAIN_MINUTES=4 WORKERS=14 bash bench/gpu_train.sh --lr 1e-4     # arguments go to step 2's ctrlc train
#   TRAIN_FROM=shipped bash bench/gpu_train.sh                       # fine-tune the shipped weights instead
#   DEVICE=cpu THROUGHPUT_CONFIG=cpu-small THROUGHPUT_STEPS=2 TRAIN_MINUTES=0.5 CROPS=1 OUT=/tmp/g \
#       bash bench/gpu_train.sh                             # a smoke test of the whole script on a CPU
#
# Prints the machine and each step's table (also in OUT/*.md); paste them into docs/BENCHMARKS.md
# with the GPU's name.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-$PWD/.venv/bin/python}
DEVICE=${DEVICE:-cuda}
WORKERS=${WORKERS:-$(( $(nproc) > 2 ? $(nproc) - 2 : 1 ))}
TRAIN_MINUTES=${TRAIN_MINUTES:-5}
THROUGHPUT_STEPS=${THROUGHPUT_STEPS:-30}
THROUGHPUT_CONFIG=${THROUGHPUT_CONFIG:-paper}
CROPS=${CROPS:-10}
TRAIN_FROM=${TRAIN_FROM:-scratch}
case "$TRAIN_FROM" in
    scratch) START=(--backbone-norm batch --train-stem true --lr 3e-4 --lr-backbone 3e-4 --warmup-steps 100) ;;
    shipped) START=(--init-weights weights/ctrlc-cpu-small-demo.pth --lr 2e-4 --lr-backbone 2e-4 --warmup-steps 20) ;;
    *) echo "gpu_train.sh: TRAIN_FROM must be scratch or shipped, got '$TRAIN_FROM'" >&2; exit 2 ;;
esac
PANORAMAS=${PANORAMAS:-$(cd .. && pwd)/shared/data/panoramas}
OUT=${OUT:-out/gpu-train}
mkdir -p "$OUT"
if [ "$DEVICE" = cuda ]; then nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader || true; fi
echo "# $(date -u '+%Y-%m-%d %H:%M UTC'), $(nproc) CPU cores, DEVICE=$DEVICE WORKERS=$WORKERS TRAIN_MINUTES=$TRAIN_MINUTES TRAIN_FROM=$TRAIN_FROM"

echo "## 1. throughput, $THROUGHPUT_CONFIG recipe, bf16"
(cd bench && "$PY" bench_train.py --config "$THROUGHPUT_CONFIG" --device "$DEVICE" --precision bf16 --workers "$WORKERS" \
    --steps "$THROUGHPUT_STEPS" --warmup 3 --only step --only loader --set model.channels_last=true --set threads=4 \
    --data synthetic:1 --data "panos:$PANORAMAS:1") | tee "$OUT/throughput.md"

echo "## 2. training ($TRAIN_FROM), layer4 dilated, $TRAIN_MINUTES min"
rm -rf "$OUT/run"
"$PY" -m apps.cli train --config cpu-small --set model.dilation=true "${START[@]}" \
    --data synthetic:1 --data "panos:$PANORAMAS:3" --device "$DEVICE" --precision bf16 \
    --batch-size 64 --epoch-size 3200 --epochs 1000 \
    --num-workers "$WORKERS" --threads 4 --max-minutes "$TRAIN_MINUTES" --checkpoint-every 0 --preview-every 0 \
    --out "$OUT/run" --no-progress "$@" 2>&1 | { grep --line-buffered -v "UserWarning: skipped\|data = \[self.dataset" || true; } \
    | tee "$OUT/train.log"

echo "## 3. against the shipped weights"
"$PY" bench/eval_finetune.py "$OUT/run" --crops-per-pano "$CROPS" | tee "$OUT/eval.md"

echo "## 4. export"
"$PY" -m apps.cli export-checkpoint "$OUT/run/last.pth" "$OUT/ctrlc-gpu.pth" --fp16
ls -l "$OUT/ctrlc-gpu.pth"
