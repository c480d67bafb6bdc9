"""How much any fusion of the two routes could gain (issue 22), from ``bench/tune_auto.py``'s
cached answers (no route is run again).

    .venv/bin/python bench/auto_headroom.py [out/tune_auto/answers.json]

Per set, horizon AUC (``metrics.horizon_auc``) of:

- the classical estimator and network + refinement as answered;
- the per-image better of the two, chosen with hindsight: an upper bound for any rule that picks
  one route per image;
- the classical zenith VP with the horizon recomputed from a vertical FoV (``camera.
  horizon_from_zenith_vp``): the classical one, the network's, the true one (what a perfect focal
  would give), and the network's only where the two FoVs differ by more than T degrees;
- a blend where the classical answer is unsure (status ``no_vertical_support`` or
  ``focal_unresolved``): the two horizons' heights at the image borders averaged with weight w on
  the network + refinement (w = 0.25, 0.5), the classical answer elsewhere, the network's where
  the classical estimator has too few lines (auto's rule).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ctrlc_core import camera  # noqa: E402
from ctrlc_core import metrics as M  # noqa: E402

GATES_DEG = (10, 15, 20, 25, 30)
BLEND_WEIGHTS = (0.25, 0.5)
UNSURE = ("no_vertical_support", "focal_unresolved")


def horizon_error(row: dict, zenith_vp, vfov: float) -> float:
    """The horizon through the polar of ``zenith_vp`` at ``vfov`` against the row's true horizon."""
    t = row["truth"]
    w, h = t["width"], t["height"]
    k = camera.intrinsics_normalized(float(camera.focal_normalized_from_vfov(vfov, w, h)))
    return float(M.horizon_errors(camera.horizon_from_zenith_vp(np.asarray(zenith_vp, np.float64), k), np.asarray(t["horizon"]), w, h)[0])


def blended_error(row: dict, w: float) -> float:
    """The blend's horizon error for one row (module docstring)."""
    t = row["truth"]
    c, n = row["answers"]["classical"], row["answers"]["network+refine"]
    if c["status"] == "too_few_lines":
        return row["errors"]["network+refine"]
    if c["status"] not in UNSURE:
        return row["errors"]["classical"]
    width, height = t["width"], t["height"]
    ys = [np.clip(camera.horizon_border_points_px(np.asarray(h, np.float64).reshape(1, 3), width, height)[0][:, 1],
                  -5 * height, 6 * height) for h in (c["horizon"], n["horizon"], t["horizon"])]
    return float(np.abs((1 - w) * ys[0] + w * ys[1] - ys[2]).max() / height)


def auc(errors) -> str:
    return f"{100 * M.horizon_auc(np.asarray(errors, np.float64)):.1f}"


def main() -> int:
    path = Path(sys.argv[1] if len(sys.argv) > 1 else "out/tune_auto/answers.json")
    if not path.is_file():
        print(f"auto_headroom: {path}: no such file (run bench/tune_auto.py --out {path.parent} first)", file=sys.stderr)
        return 2
    rows = json.loads(path.read_text())
    head = ["set", "n", "classical", "network + refine", "better of the two (hindsight)", "classical zenith, its FoV",
            "..., network FoV", "..., true FoV"] + [f"..., network FoV where they differ > {g}°" for g in GATES_DEG] \
        + [f"blend w = {w} where unsure" for w in BLEND_WEIGHTS]
    print("| " + " | ".join(head) + " |\n|" + "---|" * len(head))
    for group in dict.fromkeys(r["group"] for r in rows):
        rs = [r for r in rows if r["group"] == group]
        c = [r["errors"]["classical"] for r in rs]
        n = [r["errors"]["network+refine"] for r in rs]
        ans = [(r["answers"]["classical"], r["answers"]["network"]) for r in rs]
        own = [horizon_error(r, a["zenith_vp"], a["vfov"]) for r, (a, _) in zip(rs, ans)]
        net = [horizon_error(r, a["zenith_vp"], b["vfov"]) for r, (a, b) in zip(rs, ans)]
        true = [horizon_error(r, a["zenith_vp"], r["truth"]["vfov"]) for r, (a, _) in zip(rs, ans)]
        diff = np.degrees([abs(a["vfov"] - b["vfov"]) for a, b in ans])
        gated = [auc(np.where(diff > g, net, own)) for g in GATES_DEG]
        blends = [auc([blended_error(r, w) for r in rs]) for w in BLEND_WEIGHTS]
        print(f"| {group} | {len(rs)} | {auc(c)} | {auc(n)} | {auc(np.minimum(c, n))} | {auc(own)} | {auc(net)} | {auc(true)} | "
              + " | ".join(gated + blends) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
