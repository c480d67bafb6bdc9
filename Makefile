# Everything a fresh clone needs: `make demo` and `make test` create .venv and install when needed.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
export RERUN_ANALYTICS := off

.PHONY: demo test bench install clean train-demo export-demo eval-demo

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet -e ".[dev,colmap]"
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(PY) -m apps.label_stepper --headless --save out/demo/labels.rrd --png out/demo/labels_overlay.png

# First the precision and zero-line tests as an AVX2-only CPU runs them (oneDNN and ATen capped to
# AVX2: no bf16 kernels), whatever this CPU is; then the whole suite on this CPU as it is.
AVX2_ONLY := ONEDNN_MAX_CPU_ISA=AVX2 ATEN_CPU_CAPABILITY=avx2
test: $(STAMP)
	$(AVX2_ONLY) $(PY) -m pytest -q -p no:cacheprovider tests/test_precision.py tests/test_zero_lines.py \
		tests/test_calibrate.py tests/test_inspect.py tests/test_cli.py
	$(PY) -m pytest

bench: $(STAMP)
	$(PY) -m pip install --quiet -e ".[dev,colmap,bench]"
	cd bench && ../$(PY) bench_labels.py && ../$(PY) bench_lsd.py && ../$(PY) bench_synthetic.py && ../$(PY) bench_model.py
	@echo "with shared data: bench_yud_pseudo_vps.py, bench_pano_zenith.py, eval_classical.py, bench_lu_vp.py (see docs/BENCHMARKS.md)"
	@echo "training throughput: bench_train.py (CPU), gpu_train.sh (paper config, bf16, one GPU); live views overhead: bench_train_views.py"
	@echo "bf16 agreement needs trained weights: make train-demo (or ctrlc train ...), then bench_model.py --only agree --checkpoint out/train-demo/last.pth"

# The recipe of the demo checkpoint. Phases 1-2 (15 December): cpu-small from random init,
# synthetic scenes + random-camera crops of the TRAINING panoramas (split by panorama), validation on
# crops of the held-out panoramas, all five losses on every decoder layer, bf16 autocast: 2072 steps at
# lr 3e-4 (synthetic and panorama crops 1:1), then to step 2300 at lr 3e-5 with panorama crops 3:1.
# Phases 3-4 (20 December, issue 24): layer4 dilated (a 16x16 attention grid), 804 steps at lr 1e-4,
# then 639 steps at lr 3e-5 with --augment all, both with panorama crops 3:1 of all 119 panoramas.
# The shipped file's run (weights/ctrlc-cpu-small-demo.md) differs in that steps 2042-2072 already
# took the 3:1 mix, phase 3 started from the fp16 export of phase 2, and phases 3-4 stopped on a
# time limit (at these steps) while two other runs shared the cores.
PANORAMAS ?= ../shared/data/panoramas
TRAIN_OUT ?= out/train-demo
FINETUNE = --config cpu-small --set model.dilation=true --data synthetic:1 --data panos:$(PANORAMAS):3 --warmup-steps 0 --epochs 40
train-demo: $(STAMP)
	nice -n 10 $(PY) -m apps.cli train --config cpu-small --data synthetic:1 --data panos:$(PANORAMAS):1 \
		--precision bf16 --epochs 40 --lr-drop 34 --max-steps 2072 --out $(TRAIN_OUT) $(TRAIN_ARGS)
	nice -n 10 $(PY) -m apps.cli train --resume $(TRAIN_OUT) --data panos:$(PANORAMAS):3 --data synthetic:1 \
		--lr-drop 20 --epochs 23 --max-steps 0
	nice -n 10 $(PY) -m apps.cli train $(FINETUNE) --init-weights $(TRAIN_OUT)/last.pth --lr 1e-4 --lr-backbone 1e-4 \
		--max-steps 804 --out $(TRAIN_OUT)-dilated
	nice -n 10 $(PY) -m apps.cli train $(FINETUNE) --init-weights $(TRAIN_OUT)-dilated/last.pth --lr 3e-5 --lr-backbone 3e-5 \
		--augment all --augment-p 0.5 --max-steps 639 --out $(TRAIN_OUT)-augmented

# The shipped file from the run above (its last.pth: best.pth is chosen on 47 validation samples,
# too few to pick by), then its measured accuracy into the card and docs/BENCHMARKS.md, on the
# held-out panoramas that phases 1-2 did not train on either (PARENT: their weights).
PARENT ?= $(TRAIN_OUT)/last.pth
export-demo: $(STAMP)
	$(PY) -m apps.cli export-checkpoint $(TRAIN_OUT)-augmented/last.pth weights/ctrlc-cpu-small-demo.pth --fp16
eval-demo: $(STAMP)
	nice -n 10 $(PY) bench/eval_demo_checkpoint.py --out out/eval-demo --card --update-docs --exclude-trained-by $(PARENT)

clean:
	rm -rf $(VENV) out .pytest_cache
