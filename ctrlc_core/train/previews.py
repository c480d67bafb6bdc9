"""The validation previews of a run on disk, so that a live view can attach to a finished run
(``ctrlc train --replay RUN_DIR``), and the replay of a run folder as the hook calls it made.

Format (``RUN_DIR/previews/``, numpy ``.npz`` without pickles, each written atomically):

``samples.npz`` — what does not change during a run, written at the first evaluation (again
only when the sample ids change): ``sample_ids`` (S,) str; ``width``, ``height`` (S,) int;
``camera`` (S, 3) GT pitch, roll, vfov in radians (NaN: no full camera); ``zenith_vp``,
``horizon`` (S, 3) normalized homogeneous GT (NaN: unknown); ``segments_px`` (S, N, 4);
``line_mask`` (S, N) bool; ``vline_labels``, ``hline_labels`` (S, N) int8; ``image_<k>``
(H, W, 3) uint8 for the samples whose image the engine kept.

``step_<step:09d>_<full|preview>.npz`` — one per evaluation: ``step``, ``epoch``, ``full``,
``sample_ids`` (S,) str, ``metrics_json`` (the EvalInfo metrics as JSON), and per sample and
decoder layer ``zvp`` (S, L, 3), ``fovy`` (S, L), ``hl`` (S, L, 3), ``vline``, ``hline``
(S, L, N) float32: the network's outputs as ``SamplePreview.layers`` holds them.

:func:`load_evals` returns ``EvalInfo`` objects equal to what the hooks were given (the
calibration is recomputed from the stored final layer exactly as the engine computes it), and
:func:`replay` the run's ``StepInfo`` (from ``log.jsonl``) and ``EvalInfo`` in the order the
engine called the hooks. Pure computation: no viewer here.
"""

from __future__ import annotations

import io
import json
import math
import os
from pathlib import Path

import numpy as np

from .. import camera
from ..calibration import Calibration, calibration_from_geometry
from ..data.formats import ImageRecord
from ..jsonable import json_ready
from .events import EvalInfo, SamplePreview
from .run_folder import read_log, step_infos

FOLDER = "previews"
SAMPLES = "samples.npz"
LAYER_KEYS = ("zvp", "fovy", "hl", "vline", "hline")


def preview_calibration(layers: dict, layer: int, width: int, height: int, sample_id: str) -> Calibration:
    """The :class:`Calibration` of one decoder layer's outputs (the engine's and the replay's)."""
    return calibration_from_geometry(layers["zvp"][layer], layers["hl"][layer], float(layers["fovy"][layer]), width, height,
                                     segments_px=np.zeros((0, 4)), vline_scores=np.zeros(0), hline_scores=np.zeros(0),
                                     vline_labels=np.zeros(0, np.int8), hline_labels=np.zeros(0, np.int8),
                                     method="network", image=sample_id)


def sample_errors(sample) -> dict:
    """Errors of a ``SamplePreview``'s final prediction against its ground truth, as ``ctrlc
    evaluate`` computes them (``evaluate.image_errors``), only those its truth allows:
    ``up_error_deg``, ``zenith_error_deg``, ``pitch_error_deg``, ``roll_error_deg``,
    ``fov_error_deg`` (need the GT camera) and ``horizon_error`` (fraction of the image height;
    needs the GT horizon)."""
    from ..evaluate import image_errors

    g = sample.camera
    truth = ImageRecord(name=sample.sample_id, width=sample.width, height=sample.height, horizon=sample.horizon)
    if g is not None:
        truth.pitch, truth.roll, truth.vfov, truth.up, truth.zenith_vp = g.pitch, g.roll, g.vfov, g.up, g.zenith_vp
    errors = image_errors(sample.calibration, truth, line_labels=False)
    return {k: v for k, v in errors.items() if math.isfinite(v)}


def _write_npz(path: Path, **arrays) -> None:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(buf.getvalue())
    os.replace(tmp, path)


def _vec(v, n: int = 3) -> np.ndarray:
    return np.full(n, np.nan) if v is None else np.asarray(v, np.float64).reshape(n)


def eval_file(run_dir, step: int, full: bool) -> Path:
    return Path(run_dir) / FOLDER / f"step_{int(step):09d}_{'full' if full else 'preview'}.npz"


class PreviewWriter:
    """Writes one run's previews (``write(EvalInfo)``); the engine owns one on rank 0."""

    def __init__(self, run_dir):
        self.folder = Path(run_dir) / FOLDER
        self._ids: tuple | None = None

    def write(self, info) -> Path | None:
        samples = info.samples
        if not samples:
            return None
        self.folder.mkdir(parents=True, exist_ok=True)
        ids = tuple(s.sample_id for s in samples)
        if ids != self._ids:
            self._write_samples(samples)
            self._ids = ids
        path = eval_file(self.folder.parent, info.step, info.full)
        stack = {k: np.stack([np.asarray(s.layers[k], np.float32) for s in samples]) for k in LAYER_KEYS}
        _write_npz(path, step=np.int64(info.step), epoch=np.int64(info.epoch), full=np.bool_(info.full),
                   sample_ids=np.array(ids), metrics_json=np.array(json.dumps(json_ready(info.metrics))), **stack)
        return path

    def _write_samples(self, samples) -> None:
        cams = np.array([[c.pitch, c.roll, c.vfov] if (c := s.camera) is not None else [np.nan] * 3 for s in samples])
        images = {f"image_{k}": np.asarray(s.image, np.uint8) for k, s in enumerate(samples) if s.image is not None}
        _write_npz(self.folder / SAMPLES, sample_ids=np.array([s.sample_id for s in samples]),
                   width=np.array([s.width for s in samples]), height=np.array([s.height for s in samples]), camera=cams,
                   zenith_vp=np.stack([_vec(s.zenith_vp) for s in samples]), horizon=np.stack([_vec(s.horizon) for s in samples]),
                   segments_px=np.stack([np.asarray(s.segments_px, np.float32) for s in samples]),
                   line_mask=np.stack([np.asarray(s.line_mask, bool) for s in samples]),
                   vline_labels=np.stack([np.asarray(s.vline_labels, np.int8) for s in samples]),
                   hline_labels=np.stack([np.asarray(s.hline_labels, np.int8) for s in samples]), **images)


def _maybe(v: np.ndarray):
    return None if not np.all(np.isfinite(v)) else np.asarray(v, np.float64)


def load_evals(run_dir) -> list:
    """Every stored evaluation of ``run_dir`` as ``EvalInfo`` (ordered by step, previews before
    the full evaluation of the same step). [] when the run stored none."""
    folder = Path(run_dir) / FOLDER
    if not (folder / SAMPLES).is_file():
        return []
    with np.load(folder / SAMPLES) as z:
        static = {k: z[k] for k in z.files}
    ids = [str(s) for s in static["sample_ids"]]
    index = {sid: k for k, sid in enumerate(ids)}
    out = []
    for path in sorted(folder.glob("step_*_*.npz"), key=lambda p: (p.name.split("_")[1], p.name.endswith("_full.npz"))):
        with np.load(path) as z:
            rec = {k: z[k] for k in z.files}
        samples = []
        for j, sid in enumerate(str(s) for s in rec["sample_ids"]):
            k = index.get(sid)
            if k is None:
                continue
            w, h = int(static["width"][k]), int(static["height"][k])
            cam = static["camera"][k]
            geo = camera.CameraGeometry(w, h, *map(float, cam)) if np.all(np.isfinite(cam)) else None
            layers = {key: rec[key][j] for key in LAYER_KEYS}
            samples.append(SamplePreview(
                sample_id=sid, image=static.get(f"image_{k}"), width=w, height=h, camera=geo,
                zenith_vp=_maybe(static["zenith_vp"][k]), horizon=_maybe(static["horizon"][k]), layers=layers,
                segments_px=static["segments_px"][k], line_mask=static["line_mask"][k],
                vline_labels=static["vline_labels"][k], hline_labels=static["hline_labels"][k],
                calibration=preview_calibration(layers, -1, w, h, sid)))
        out.append(EvalInfo(int(rec["step"]), int(rec["epoch"]), bool(rec["full"]), json.loads(str(rec["metrics_json"])), samples))
    return out


def replay(run_dir) -> list[tuple[str, object]]:
    """A finished (or running) run as the hook calls the engine made: [("on_step", StepInfo) |
    ("on_eval", EvalInfo)], in the engine's order (at one step: the step, the preview, the full
    evaluation). Full evaluations without stored previews (older runs) come from the log, with
    no samples. Raises FileNotFoundError (one line) when ``run_dir`` has no log."""
    run_dir = Path(run_dir)
    if not (run_dir / "log.jsonl").is_file():
        raise FileNotFoundError(f"{run_dir}: no log.jsonl (not a ctrlc train run folder)")
    rows = read_log(run_dir)
    events = [((s.step, 0), "on_step", s) for s in step_infos(rows)]
    evals = load_evals(run_dir)
    stored_full = {e.step for e in evals if e.full}
    for e in evals:
        events.append(((e.step, 2 if e.full else 1), "on_eval", e))
    for r in rows:
        if r.get("kind") == "eval" and int(r["step"]) not in stored_full:
            metrics = {k[len("val/"):]: v for k, v in r.items() if k.startswith("val/")}
            events.append(((int(r["step"]), 2), "on_eval", EvalInfo(int(r["step"]), int(r["epoch"]), True, metrics, [])))
    events.sort(key=lambda e: e[0])
    return [(name, payload) for _, name, payload in events]
