# Everything a fresh clone needs: `make demo` and `make test` create .venv and install when needed.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
export RERUN_ANALYTICS := off

.PHONY: demo test bench install clean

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
	@echo "bf16 agreement needs trained weights: train_briefly.py --minutes 12, then bench_model.py --only agree --checkpoint PATH"

clean:
	rm -rf $(VENV) out .pytest_cache
