"""Shared bits of the bench scripts: where the data is, which panoramas the shipped network
trained on, and how the machine is described."""

from __future__ import annotations

import csv
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def shared_data_dir() -> Path:
    return Path(os.environ.get("CTRLC_SHARED_DATA", REPO.parent / "shared" / "data"))


def manifest_rows(folder: Path) -> list[dict]:
    """The rows of ``folder``'s MANIFEST.tsv, in order."""
    with open(folder / "MANIFEST.tsv", newline="") as fh:
        return list(csv.DictReader(fh, delimiter="\t"))


def shipped_held_out() -> set[str]:
    """The panorama file names that validate the shipped network (the model card beside
    ``shipped_checkpoint()``, which ``$CTRLC_SHIPPED_WEIGHTS`` may point elsewhere): the only
    panoramas it never trained on."""
    from ctrlc_core.model.shipped import shipped_checkpoint

    weights = shipped_checkpoint()
    card = None if weights is None else weights.with_suffix(".json")
    if card is None or not card.is_file():
        raise SystemExit(f"no model card beside the shipped weights ({weights}): its held-out panoramas are unknown")
    held = json.loads(card.read_text())["provenance"]["held_out"]
    return {name for files in held.values() for name in files}


def machine() -> str:
    try:
        cpu = next(l.split(":", 1)[1].strip() for l in open("/proc/cpuinfo") if l.startswith("model name"))
    except (OSError, StopIteration):
        cpu = platform.processor() or "unknown CPU"
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, load {load:.2f}"


def median_time(fn, repeats: int, warmup: int = 2) -> float:
    """Median wall time of ``fn()`` in seconds."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times))


BASELINE_SCRIPT = r"""
import json, sys, time
sys.path.insert(0, sys.argv[3])
import numpy as np
from ctrlc_core import classical as C
from ctrlc_core.imageio import read_rgb
out = []
for path in json.load(open(sys.argv[1])):
    img = read_rgb(path)
    t = time.perf_counter()
    e = C.estimate(img, seed=int(sys.argv[4]))
    dt = time.perf_counter() - t
    out.append({"zenith_vp": e.zenith_vp.tolist(), "horizon": e.horizon.tolist(), "vfov": e.vfov, "pitch": e.pitch,
                "roll": e.roll, "status": e.status, "time_s": dt})
json.dump(out, open(sys.argv[2], "w"))
"""


def baseline_predictions(src: Path, paths: list, seed: int = 0) -> list:
    """Run ANOTHER version's ``classical.estimate`` (a folder holding its ``ctrlc_core``, e.g.
    ``git archive <commit> ctrlc_core | tar -x -C DIR``) on image files, in a subprocess of this
    Python -> one dict per image (zenith_vp, horizon, vfov, pitch, roll, status, time_s), the
    fields ``evaluate.image_errors`` reads, for a baseline scored in the same run."""
    import json
    import subprocess
    import sys
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        script, inp, outp = Path(tmp) / "baseline.py", Path(tmp) / "in.json", Path(tmp) / "out.json"
        script.write_text(BASELINE_SCRIPT)
        inp.write_text(json.dumps([str(p) for p in paths]))
        subprocess.run([sys.executable, str(script), str(inp), str(outp), str(src), str(seed)], check=True)
        out = json.loads(outp.read_text())
    for d in out:
        d["zenith_vp"], d["horizon"] = np.array(d["zenith_vp"]), np.array(d["horizon"])
    return out
