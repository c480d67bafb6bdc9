# Everything a fresh clone needs: `make demo` and `make test` create .venv and install when needed.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
export RERUN_ANALYTICS := off

.PHONY: demo test bench install clean train-demo

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet -e ".[dev]"
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(PY) -m apps.label_stepper --headless --save out/demo/labels.rrd --png out/demo/labels_overlay.png

test: $(STAMP)
	$(PY) -m pytest

bench: $(STAMP)
	$(PY) -m pip install --quiet -e ".[dev,bench]"
	cd bench && ../$(PY) bench_labels.py && ../$(PY) bench_lsd.py && ../$(PY) bench_synthetic.py && ../$(PY) bench_model.py
	@echo "with shared data: bench_yud_pseudo_vps.py, bench_pano_zenith.py, eval_classical.py, bench_lu_vp.py (see docs/BENCHMARKS.md)"
	@echo "training throughput: bench_train.py (CPU), gpu_train.sh (paper config, bf16, one GPU); live views overhead: bench_train_views.py"
	@echo "bf16 agreement needs trained weights: make train-demo (or ctrlc train ...), then bench_model.py --only agree --checkpoint out/train-demo/last.pth"

# The recipe of the demo checkpoint: cpu-small, synthetic scenes + random-camera crops of the
# TRAINING panoramas (split by panorama), validation on crops of the held-out panoramas, all five
# losses on every decoder layer. More: make train-demo TRAIN_ARGS="--resume out/train-demo --epochs 40"
PANORAMAS ?= ../shared/data/panoramas
TRAIN_OUT ?= out/train-demo
train-demo: $(STAMP)
	nice -n 10 $(PY) -m apps.cli train --config cpu-small --data synthetic:1 --data panos:$(PANORAMAS):1 \
		--out $(TRAIN_OUT) $(TRAIN_ARGS)

clean:
	rm -rf $(VENV) out .pytest_cache
