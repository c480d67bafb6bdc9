"""The classical estimator with and without a file's EXIF focal as its FoV prior
(``calibrate.classical_calibrate(exif_prior=...)``), on files that carry one.

    .venv/bin/python bench/eval_exif_prior.py [--crops-per-pano 2] [--check-crops-per-pano 6] [--out out/exif_prior]

Sets:

- York Urban train (51): its files' own EXIF (FocalLengthIn35mmFilm 35 mm: 647 px by the
  diagonal rule, 4% below the calibrated 674.9 px);
- random-camera crops (640x480, GSV protocol) of the shared panoramas, written as JPEG files
  with the crop's focal as ``FocalLengthIn35mmFilm`` rounded to the millimetre, as a camera
  writes it: tuning crops of the panoramas outside the shipped network's held-out list, check
  crops of those 15 (the crops of ``bench/tune_classical.py``, same seeds);
- the same crops tagged with 1.6 times their focal: a centre crop of a wider frame that kept its
  EXIF and its aspect ratio, which the crop guard cannot see (the risk of the default).

Per set: horizon AUC with its 95% bootstrap interval, and the change from the estimator without
the prior with the paired interval. Markdown to stdout.
"""

from __future__ import annotations

import argparse
import datetime
import math
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

from _common import machine, manifest_rows, shared_data_dir, shipped_held_out  # noqa: E402

from ctrlc_core import camera  # noqa: E402
from ctrlc_core import metrics as M  # noqa: E402
from ctrlc_core.calibrate import ClassicalCalibrator  # noqa: E402
from ctrlc_core.data.formats import load_records  # noqa: E402
from ctrlc_core.imageio import FILM_DIAGONAL_MM, load_image  # noqa: E402

EXIF_IFD, FOCAL_35MM = 0x8769, 0xA405


def write_tagged(path: Path, rgb: np.ndarray, focal_px: float) -> None:
    """``rgb`` as a JPEG whose EXIF gives ``focal_px`` as a 35 mm equivalent rounded to the mm."""
    from PIL import Image

    h, w = rgb.shape[:2]
    exif = Image.Exif()
    exif.get_ifd(EXIF_IFD)[FOCAL_35MM] = int(round(focal_px * FILM_DIAGONAL_MM / math.hypot(w, h)))
    Image.fromarray(rgb).save(path, quality=95, exif=exif)


def build_crops(out: Path, per_pano: int, check_per_pano: int) -> list[tuple[str, Path, Path, np.ndarray]]:
    """(set, exact-tag file, 1.6x-tag file, true horizon) per crop."""
    from tqdm import tqdm

    from ctrlc_core.data.records import load_panorama, panorama_crop_record
    from ctrlc_core.data.splits import PROTOCOLS, sample_view

    shared = shared_data_dir()
    held = shipped_held_out()
    rows = []
    for k, row in enumerate(tqdm(manifest_rows(shared / "panoramas"), desc="crops")):
        group, n = ("check crops", check_per_pano) if row["file"] in held else ("tuning crops", per_pano)
        pano = None
        rng = np.random.default_rng([7, k])
        for j in range(n):
            fov, pitch, roll, yaw = sample_view(rng, PROTOCOLS["gsv"])
            exact, wide = out / f"{k:03d}_{j}.jpg", out / f"{k:03d}_{j}_x1.6.jpg"
            pano = pano if pano is not None else load_panorama(shared / "panoramas" / row["file"])
            rec = panorama_crop_record(pano, (640, 480), *np.radians([fov, pitch, roll]), yaw, f"{row['file']}#{j}")
            f = float(camera.focal_px_from_vfov(math.radians(fov), 480))
            write_tagged(exact, rec.image, f)
            write_tagged(wide, rec.image, 1.6 * f)
            rows.append((group, exact, wide, np.asarray(rec.horizon, np.float64)))
    return rows


def errors(calibrator: ClassicalCalibrator, paths: list[Path], truths: list[np.ndarray]) -> np.ndarray:
    out = []
    for p, t in zip(paths, truths):
        cal = calibrator.calibrate(load_image(p))
        out.append(float(M.horizon_errors(np.asarray(cal.horizon), t, cal.width, cal.height)[0]))
    return np.asarray(out)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--crops-per-pano", type=int, default=2)
    ap.add_argument("--check-crops-per-pano", type=int, default=6)
    ap.add_argument("--out", type=Path, default=REPO / "out" / "exif_prior")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    shared = shared_data_dir()
    _, yud = load_records(shared / "yud_train" / "gt.csv")
    sets = {"York Urban train": ([Path(r.image_path) for r in yud], None, [np.asarray(r.horizon) for r in yud])}
    for group, exact, wide, truth in build_crops(args.out, args.crops_per_pano, args.check_crops_per_pano):
        paths, wides, truths = sets.setdefault(group, ([], [], []))
        paths.append(exact), wides.append(wide), truths.append(truth)
    without, with_prior = ClassicalCalibrator(exif_prior=False), ClassicalCalibrator(exif_prior=True)
    print(f"{machine()}, {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC; "
          f"`bench/eval_exif_prior.py --crops-per-pano {args.crops_per_pano} --check-crops-per-pano {args.check_crops_per_pano}`\n")
    print("| set | n | without the prior: AUC % [95% CI] | EXIF prior: AUC % [95% CI] | change [paired 95% CI] "
          "| EXIF 1.6x the focal: AUC % | change [paired 95% CI] |")
    print("|---|---|---|---|---|---|---|")
    for name, (paths, wides, truths) in sets.items():
        base = errors(without, paths, truths)
        prior = errors(with_prior, paths, truths)
        cells = [name, str(len(paths)), auc_text(base), auc_text(prior), change_text(prior, base)]
        if wides is not None:
            wrong = errors(with_prior, wides, truths)
            cells += [auc_text(wrong), change_text(wrong, base)]
        else:
            cells += ["–", "–"]
        print("| " + " | ".join(cells) + " |", flush=True)
    return 0


def auc_text(errs: np.ndarray) -> str:
    lo, hi = M.horizon_auc_interval(errs)
    return f"{100 * M.horizon_auc(errs):.1f} [{100 * lo:.1f}, {100 * hi:.1f}]"


def change_text(errs: np.ndarray, base: np.ndarray) -> str:
    d, lo, hi = M.horizon_auc_change_interval(base, errs)
    return f"{100 * d:+.1f} [{100 * lo:+.1f}, {100 * hi:+.1f}]"


if __name__ == "__main__":
    raise SystemExit(main())
