"""What the line-score refinement (``ctrlc_core/refine.py``) does to a network's answer, and
which horizon mode to use.

    .venv/bin/python bench/eval_refine.py DATA --checkpoint CKPT [--limit N]
    .venv/bin/python bench/eval_refine.py DATA --oracle [--flip 0.1] [--offset-deg 5] [--fov-offset-deg 8]

DATA is anything ``ctrlc evaluate`` reads (York Urban ``gt.csv``, a build-benchmark CSV, ...).

``--checkpoint``: the network alone against network + refinement with each horizon mode
(``fused``, ``vps``, ``polar``, each with the FoV refined), with the fused horizon but the
network's FoV, with the FoV from the zenith's orthogonality to the horizontal VPs alone
(``fov_mode="orthogonality"``, the default before the horizon search), with the guard of
0.25 H of the network's horizon (the default before 22 December; now 0.5 H), and with the fused horizon but the horizon head's answer where no horizontal VP
gives one (``horizon_fallback="network"``, the behaviour before commit 679df85; the default takes
the refined zenith's polar), all from one forward per image (``evaluate.run_methods``).

``--oracle``: no network. A stand-in "network" that answers the ground truth turned by
``--offset-deg`` (a random rotation of the up direction by that angle) with the FoV off by
±``--fov-offset-deg``, and scores the image's LSD segments from their ground-truth labels
(``labels.convergence_labels`` against the true zenith, ``label_against_any`` against the true
horizontal VPs: positive 0.9, negative 0.1, ignored 0.5), each label flipped with probability
``--flip``. It measures what the refinement can recover when the line classifier is that good,
on real segments, whatever the current checkpoint is. The segments are the network route's:
LSD, then 512 length-weighted slots, each distinct segment once.

Prints the machine, then one markdown table per run (``report.format_tables``), then each
variant's horizon AUC change from the default refinement (``+refine fused``) with its paired 95%
bootstrap interval over the images (``metrics.horizon_auc_change_interval``).
"""

from __future__ import annotations

import argparse
import datetime
import sys
import zlib
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine  # noqa: E402

from ctrlc_core import camera  # noqa: E402
from ctrlc_core import evaluate as E  # noqa: E402
from ctrlc_core import report  # noqa: E402
from ctrlc_core import labels as LB  # noqa: E402
from ctrlc_core import metrics as M  # noqa: E402
from ctrlc_core import lines as L  # noqa: E402
from ctrlc_core.calibration import calibration_from_geometry  # noqa: E402
from ctrlc_core.data.formats import load_records  # noqa: E402
from ctrlc_core.preprocess import PreprocessOptions, detect_segments, sample_lines  # noqa: E402
from ctrlc_core.refine import RefineParams  # noqa: E402

MODES = ("fused", "vps", "polar")


class OracleCalibrator:
    """The stand-in network of ``--oracle`` (module docstring); ``records`` by image path."""

    method = "network"

    def __init__(self, records: dict, flip: float, offset_deg: float, fov_offset_deg: float, seed: int = 0):
        self.records, self.flip, self.offset, self.fov_offset = records, flip, offset_deg, fov_offset_deg
        self.options = PreprocessOptions(seed=seed)
        self.seed = seed

    def prepare(self, loaded):
        return loaded

    def calibrate_prepared(self, prepared):
        return [self._one(p) for p in prepared]

    def _one(self, loaded):
        rec = self.records[str(loaded.path)]
        rng = np.random.default_rng([self.seed, zlib.crc32(rec.name.encode())])
        segs_px = detect_segments(loaded, self.options)
        _, mask, index = sample_lines(segs_px, loaded.width, loaded.height, self.options, rng)
        segs_px = segs_px[np.unique(index[mask & (index >= 0)])]
        lines = L.segments_to_lines(L.normalize_segments(segs_px, loaded.width, loaded.height))
        scores = []
        for lab in (LB.convergence_labels(lines, rec.zenith_vp)[:, 0], LB.label_against_any(lines, rec.horizontal_vps)):
            lab = np.where((rng.random(len(lab)) < self.flip) & (lab >= 0), 1 - lab, lab)
            scores.append(np.select([lab == 1, lab == 0], [0.9, 0.1], 0.5))
        # the answer: the true up direction turned by offset_deg about a random axis orthogonal to it
        up = camera.unit(rec.up)
        axis = camera.unit(np.cross(up, rng.normal(size=3)))
        t = np.radians(self.offset)
        up_net = up * np.cos(t) + np.cross(axis, up) * np.sin(t)
        vfov = rec.vfov + np.radians(self.fov_offset) * rng.choice([-1.0, 1.0])
        f_n = float(camera.focal_normalized_from_vfov(vfov, loaded.width, loaded.height))
        return calibration_from_geometry(camera.zenith_vp_from_up(up_net, f_n), camera.horizon_from_up(up_net, f_n), vfov,
                                         loaded.width, loaded.height, segments_px=segs_px, vline_scores=scores[0],
                                         hline_scores=scores[1], vline_labels=(scores[0] > 0.5).astype(np.int8),
                                         hline_labels=(scores[1] > 0.5).astype(np.int8), method="network")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data")
    ap.add_argument("--checkpoint")
    ap.add_argument("--config", default=None)
    ap.add_argument("--oracle", action="store_true")
    ap.add_argument("--flip", type=float, default=0.1)
    ap.add_argument("--offset-deg", type=float, default=5.0)
    ap.add_argument("--fov-offset-deg", type=float, default=8.0)
    ap.add_argument("--limit", type=int, default=None)
    ap.add_argument("--curve", help="PNG of the cumulative horizon errors")
    args = ap.parse_args()
    fmt, records = load_records(args.data)
    records = records[: args.limit] if args.limit else records
    variants = {"network": None, "+refine fused, FoV kept": RefineParams(fov_mode="network"),
                "+refine fused, FoV by orthogonality only": RefineParams(fov_mode="orthogonality"),
                "+refine fused, guard 0.25 H": RefineParams(max_horizon_change=0.25),
                "+refine fused, horizon head where no VP": RefineParams(horizon_fallback="network"),
                **{f"+refine {m}": RefineParams(horizon_mode=m) for m in MODES}}
    if args.oracle:
        records = [r for r in records if r.horizontal_vps is not None or "horizontal_vps_px" in r.pixel_gt]
        calibrator = OracleCalibrator({str(r.image_path): r for r in records}, args.flip, args.offset_deg, args.fov_offset_deg)
        what = (f"oracle scores (labels flipped with p = {args.flip:g}), answer off by {args.offset_deg:g}° (up) "
                f"and ±{args.fov_offset_deg:g}° (FoV)")
    else:
        from ctrlc_core.calibrate import build_calibrator

        calibrator, _ = build_calibrator(args.checkpoint, "network", args.config)
        what = f"checkpoint {args.checkpoint}"
    run = E.run_methods(records, [E.EvalMethod(calibrator, variants)])
    print(f"{datetime.date.today()}, {machine()}")
    print(f"{Path(args.data).name} ({fmt}), {len(run.records)} images, {len(run.errors)} left out; {what}\n")
    print(report.format_tables({k: r.summary for k, r in run.results.items()}))
    base = [row["horizon_error"] for row in run.results["+refine fused"].rows]
    print("\n| method | horizon AUC change from +refine fused, points [paired 95% CI] |\n|---|---|")
    for label, result in run.results.items():
        if label != "+refine fused":
            d, lo, hi = M.horizon_auc_change_interval(base, [row["horizon_error"] for row in result.rows])
            print(f"| {label} | {100 * d:+.1f} [{100 * lo:+.1f}, {100 * hi:+.1f}] |")
    if args.curve:
        from ctrlc_viz.curves import save_horizon_curves

        save_horizon_curves(args.curve, run.curves(), title=f"{Path(args.data).name}: {what}")


if __name__ == "__main__":
    main()
