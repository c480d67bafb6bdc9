"""Build a GSV/SUN360-style benchmark from a folder of equirectangular panoramas.

Each panorama gives ``crops_per_pano`` perspective views (``panorama.py``) with sampled FoV,
pitch, roll and yaw (the protocol of Lee et al.: FoV 40-80° for GSV, 40-90° for SUN360, pitch
-30..40°, roll -20..20°, yaw uniform), or with (FoV, pitch, roll) drawn from an official list.
Panoramas, not crops, are split into train/val/test. The output folder holds

* ``images/<panorama stem>/<protocol>_<k>_<fov>_<pitch>_<roll>_<focal>.jpg`` (and ``..._line.csv``
  with ``write_lines``: LSD segments x0, y0, x1, y1 in pixels, the official line-file format);
* ``<protocol>_train.csv``, ``<protocol>_val.csv``, ``<protocol>_test.csv`` in the OFFICIAL list
  format (no header): image path, line-file path (empty without ``write_lines``), FoV [deg],
  pitch [deg], roll [deg], focal [px], then the two pseudo horizontal VPs x0, y0, x1, y1 in
  pixels. Paths are relative to the output folder, so ``formats.load_official_list`` reads it;
and returns a :class:`BuildReport` (the settings, each panorama's split, the skipped files and
why), also written as ``build_report.json`` beside the lists (with the panorama folder, so that
training can refuse to validate on panoramas it trains on); progress goes to an
optional callback, so this module prints nothing.

The pseudo VPs come from LSD on the written JPEG and ``labels.trace_labels`` with the exact GT
zenith and horizon (angular horizon test, as the official generator). A view where fewer than two
are found (or with at most 10 segments, which the official loader rejects) is drawn again, up to
``max_tries`` times, then given up and counted. Angles drawn from ranges are rounded to 0.01° so
that the CSV holds the exact ground truth of the image.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from .. import camera
from .. import labels as LB
from .. import lines as L
from .formats import read_official_list, write_line_file
from .panorama import EquirectPanorama
from .records import PanoramaError, list_panoramas, read_panorama  # noqa: F401 (PanoramaError: what a build skips)
from .splits import PROTOCOLS, SPLITS, hash_splits, sample_view

MIN_SEGMENTS = 11  # the official loader asserts more than 10 segments


@dataclass
class BuildReport:
    """What a build wrote: its settings, crops per split, each panorama's split, skipped files
    (path, reason), views given up for lack of pseudo VPs, and the CSV paths."""

    out_dir: Path
    settings: dict = field(default_factory=dict)
    rows: dict = field(default_factory=lambda: {s: 0 for s in SPLITS})
    panoramas: dict = field(default_factory=dict)
    skipped: list = field(default_factory=list)
    rejected_views: int = 0
    csv_paths: dict = field(default_factory=dict)

    @property
    def crops(self) -> int:
        return sum(self.rows.values())

    def as_dict(self) -> dict:
        """JSON-ready: the settings, rows per split, rejected views, panorama splits, skipped files."""
        return dict(**self.settings, rows=self.rows, rejected_views=self.rejected_views, panoramas=self.panoramas,
                    skipped=[{"path": p, "reason": r} for p, r in self.skipped])


def read_param_list(path: str | Path) -> np.ndarray:
    """(N, 3) (FoV, pitch, roll) in degrees from an official list CSV such as the GSV test list."""
    rows = read_official_list(path)
    if not rows:
        raise ValueError(f"{path}: no rows")
    return np.array([[r.vfov_deg, r.pitch_deg, r.roll_deg] for r in rows], float)


def pseudo_vps(image_rgb: np.ndarray, geo: camera.CameraGeometry, rng: np.random.Generator):
    """LSD segments (N, 4) px and the pseudo horizontal VPs (k, 3) normalized of one view, with
    the trace's status string."""
    ls = L.extract_lines(image_rgb)
    trace = LB.pseudo_vp_trace(ls.segments, geo.zenith_vp, geo.horizon, focal_n=geo.focal_n, seed=rng)  # training's pipeline
    return ls.segments_px, trace.horizontal_vps, trace.status


def vps_to_pixels(vps: np.ndarray, width: int, height: int, min_z: float = 1e-6) -> np.ndarray:
    """(k, 3) homogeneous normalized points -> (k, 2) pixels; points at infinity are pushed out to
    |z| = min_z (huge but finite coordinates, as the official lists hold)."""
    v = np.asarray(vps, float).reshape(-1, 3)
    z = np.where(np.abs(v[:, 2]) < min_z, np.copysign(min_z, np.where(v[:, 2] == 0, 1.0, v[:, 2])), v[:, 2])
    return camera.normalized_to_pixels(v[:, :2] / z[:, None], width, height)


def _fmt(x: float) -> str:
    return repr(float(x))


def build_benchmark(
    pano_dir: str | Path,
    out_dir: str | Path,
    protocol: str = "gsv",
    crops_per_pano: int = 10,
    size: tuple[int, int] = (640, 640),
    split: tuple[float, float, float] = (0.8, 0.1, 0.1),
    seed: int = 0,
    write_lines: bool = False,
    param_list: str | Path | None = None,
    max_tries: int = 5,
    jpeg_quality: int = 95,
    progress: Callable[[str, int, int, BuildReport], None] | None = None,
) -> BuildReport:
    """Write the benchmark (module docstring). Bad panoramas are skipped and listed in the report.

    size (W, H) of the crops in pixels; split: fractions of the usable panoramas for
    train/val/test; seed fixes splits, views and pseudo-VP sampling (every panorama has its own
    random stream, ``default_rng([seed, 2, index])`` with its index among the usable ones).
    ``progress(stage, done, total, report)`` is called after each panorama of each stage
    (``"check"``, then ``"crop"``).
    """
    if protocol not in PROTOCOLS:
        raise ValueError(f"protocol must be one of {sorted(PROTOCOLS)}, got {protocol!r}")
    ranges = PROTOCOLS[protocol]
    params = read_param_list(param_list) if param_list is not None else None
    width, height = (int(v) for v in size)
    out_dir = Path(out_dir)
    settings = dict(pano_dir=str(Path(pano_dir).resolve()), protocol=protocol, crops_per_pano=crops_per_pano,
                    size=[width, height], split=list(split), split_method="hash", seed=seed,
                    write_lines=write_lines, param_list=None if param_list is None else str(param_list), max_tries=max_tries)
    report = BuildReport(out_dir, settings)
    report_progress = progress or (lambda *a: None)
    panos = []
    candidates = list_panoramas(pano_dir)
    for i, path in enumerate(candidates):
        try:
            read_panorama(path)
            panos.append(path)
        except PanoramaError as err:
            report.skipped.append((str(path), str(err)))
        report_progress("check", i + 1, len(candidates), report)
    splits = hash_splits([p.name for p in panos], split, seed)  # (seed, name) alone: stable when files come and go
    rows: dict[str, list] = {s: [] for s in SPLITS}
    out_dir.mkdir(parents=True, exist_ok=True)

    for index, path in enumerate(panos):
        pano = EquirectPanorama(read_panorama(path))
        rng = np.random.default_rng([seed, 2, index])
        sub = Path("images") / path.stem
        (out_dir / sub).mkdir(parents=True, exist_ok=True)
        report.panoramas[path.name] = splits[path.name]
        for k in range(crops_per_pano):
            for _ in range(max_tries):
                fov, pitch, roll, yaw = sample_view(rng, ranges, params)
                view, geo = pano.view(width, height, np.radians(fov), np.radians(pitch), np.radians(roll), yaw)
                _, jpeg = cv2.imencode(".jpg", cv2.cvtColor(view, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
                stored = cv2.cvtColor(cv2.imdecode(jpeg, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)  # what readers will see
                segs, hvps, status = pseudo_vps(stored, geo, rng)
                if status == "ok" and len(segs) >= MIN_SEGMENTS:
                    break
            else:
                report.rejected_views += 1
                continue
            name = f"{protocol}_{k:03d}_{fov:.0f}_{pitch:.0f}_{roll:.0f}_{geo.focal_px:.0f}"
            image_rel = (sub / f"{name}.jpg").as_posix()
            (out_dir / image_rel).write_bytes(jpeg.tobytes())
            line_rel = ""
            if write_lines:
                line_rel = (sub / f"{name}_line.csv").as_posix()
                write_line_file(out_dir / line_rel, segs)
            vps_px = vps_to_pixels(hvps[:2], width, height)
            rows[splits[path.name]].append([image_rel, line_rel, _fmt(fov), _fmt(pitch), _fmt(roll), _fmt(geo.focal_px),
                                            *(_fmt(v) for v in vps_px.ravel())])
        report.rows = {s: len(r) for s, r in rows.items()}
        report_progress("crop", index + 1, len(panos), report)

    for s in SPLITS:
        report.csv_paths[s] = out_dir / f"{protocol}_{s}.csv"
        with open(report.csv_paths[s], "w", newline="") as fh:
            csv.writer(fh).writerows(rows[s])
        report.rows[s] = len(rows[s])
    # beside the lists: what they were made from (training refuses to validate on the panoramas it trains on)
    (out_dir / "build_report.json").write_text(json.dumps(report.as_dict(), indent=1))
    return report
