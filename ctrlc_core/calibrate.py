"""Single-image calibration: image in, pitch / roll / FoV / horizon / zenith VP out.

The routes: the network (:class:`~ctrlc_core.network_calibrator.Calibrator`, a CTRL-C network
with the official inference pipeline; see that module), the weight-free classical estimator
(:class:`ClassicalCalibrator`, ``ctrlc_core.classical``, on the same segments) and the upright
baseline (:class:`UprightCalibrator`). All return a :class:`~ctrlc_core.calibration.Calibration`;
:func:`build_calibrator` picks the route ``ctrlc calibrate`` takes, and :func:`calibrate_paths`
runs any of them over many files in input order, carrying on past bad images (what the CLI and
the viewers use).

This module does not import torch: the network route's names (``Calibrator``, ``Inspection``,
``FeatureGrid``, ``model_options``, ``CheckpointLoadError``) are imported from
``network_calibrator`` on first use, so the classical route starts in a fraction of the time.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from os import PathLike
from typing import TYPE_CHECKING

import numpy as np

from . import camera, classical
from . import lines as L
from .calibration import Calibration, KnownFocal, calibration_from_geometry
from .imageio import ImageError, LoadedImage, as_loaded_image, exif_focal, load_image
from .jsonable import json_ready
from .lazy import lazy_exports
from .model.configs import ModelConfig
from .preprocess import PreprocessOptions, detect_segments
from .refine import RefineParams

if TYPE_CHECKING:
    from .network_calibrator import Calibrator

METHODS = ("auto", "network", "classical")

# Names of the network route, imported (with torch) on first use.
__getattr__, __dir__ = lazy_exports(__name__, __package__, {
    "Calibrator": "network_calibrator", "FeatureGrid": "network_calibrator", "Inspection": "network_calibrator",
    "model_options": "network_calibrator", "FEW_LINES": "network_calibrator", "CheckpointLoadError": "model.checkpoint"})


# ---------------------------------------------------------------------------------------------
# The classical route
# ---------------------------------------------------------------------------------------------


def classical_calibrate(image, seed: int = 0, options: PreprocessOptions | None = None,
                        focal: KnownFocal | None = None, params: "classical.ClassicalParams | None" = None,
                        exif_prior: bool = True) -> Calibration:
    """The weight-free estimator of ``ctrlc_core.classical`` on the same segments as the network
    route (LSD on the working copy, original pixel coordinates) -> :class:`Calibration` with
    ``method="classical"``. Every detected segment is reported; its labels are the estimator's
    assignments (vertical: the zenith VP; horizontal: one of the horizontal VPs). The estimator's
    own pitch, roll and focal (same convention) are reported, with its ``confidence``; ``extras``
    hold its status, messages and evidence (``classical_*``). ``focal`` (:class:`KnownFocal`):
    the estimator is given the focal and solves only for the rotation (``focal_source`` "given" /
    "exif"; an EXIF without a usable focal falls back to estimation, ``extras["focal_note"]``).
    ``params``: the estimator's ``ClassicalParams`` (default: the documented ones).
    ``exif_prior``: without a known focal, the focal in a file's EXIF (``imageio.exif_focal``: not
    a crop's, a zoom's or a panorama's) centres the estimator's FoV prior
    (``ClassicalParams.with_focal_prior``); the focal is still estimated, and
    ``extras["focal_prior"]`` says what the prior was."""
    options = options or PreprocessOptions()
    loaded = as_loaded_image(image, options.max_side)
    segs_px = detect_segments(loaded, options)
    focal_px, source, note = focal.resolve(loaded.width, loaded.height, loaded.path) if focal is not None else (None, "estimated", "")
    params = params or classical.DEFAULT_PARAMS
    prior = None
    if focal_px is None and exif_prior and loaded.path:
        exif = exif_focal(loaded.path, loaded.width, loaded.height)
        if exif.focal_px is not None:
            vfov_deg = math.degrees(camera.vfov_from_focal_px(exif.focal_px, loaded.height))
            params = params.with_focal_prior(vfov_deg)
            prior = {"source": "exif", "vfov_deg": vfov_deg, "focal_px": float(exif.focal_px), "note": exif.how}
        elif exif.refused:  # an EXIF focal that does not describe the image (a crop): say so
            prior = {"source": None, "note": exif.how}
    est = classical.estimate_from_lines(L.LineSet.from_segments_px(segs_px, loaded.width, loaded.height), seed=seed,
                                        focal_px=focal_px, params=params)
    v = (est.assignment == classical.ZENITH).astype(np.int8)
    h = (est.assignment > 0).astype(np.int8)
    extras = {"num_segments_detected": int(len(segs_px)), "classical_status": est.status,
              "classical_messages": list(est.messages), "classical_evidence": json_ready(est.evidence)}
    if note:
        extras["focal_note"] = note
    if prior is not None:
        extras["focal_prior"] = prior
    cal = calibration_from_geometry(est.zenith_vp, est.horizon, est.vfov, loaded.width, loaded.height,
                                    segments_px=segs_px, vline_scores=v.astype(np.float64), hline_scores=h.astype(np.float64),
                                    vline_labels=v, hline_labels=h, method="classical", checkpoint=None,
                                    precision=None, image=loaded.path, extras=extras)
    cal.pitch_deg, cal.roll_deg = math.degrees(float(est.pitch)), math.degrees(float(est.roll))
    cal.focal_px = float(est.focal_px)
    cal.confidence, cal.focal_source = float(est.confidence), source
    return cal


class ClassicalCalibrator:
    """The classical estimator behind the interface of :class:`Calibrator` (``options``,
    ``prepare``, ``calibrate_prepared``, ``calibrate``), for :func:`calibrate_paths` and the apps."""

    method = "classical"
    checkpoint = None
    precision = None

    def __init__(self, options: PreprocessOptions | None = None, seed: int | None = None, focal: KnownFocal | None = None,
                 exif_prior: bool = True):
        self.options = options or PreprocessOptions()
        self.seed = self.options.seed if seed is None else seed
        self.focal = focal  # a KnownFocal: the estimator solves only for the rotation
        self.exif_prior = exif_prior  # no known focal: a file's EXIF focal centres the FoV prior (classical_calibrate)

    def prepare(self, image) -> LoadedImage:
        return as_loaded_image(image, self.options.max_side)

    def calibrate_prepared(self, prepared: Sequence[LoadedImage]) -> list[Calibration]:
        return [classical_calibrate(p, seed=self.seed, options=self.options, focal=self.focal, exif_prior=self.exif_prior)
                for p in prepared]

    def calibrate(self, image) -> Calibration:
        return self.calibrate_prepared([self.prepare(image)])[0]


class UprightCalibrator:
    """The trivial baseline: every image is an upright camera (pitch 0, roll 0: the horizon
    through the image centre, the zenith VP at infinity straight up) with one fixed vertical FoV
    (e.g. the mean of the training distribution). It reads no pixels. Same interface as
    :class:`ClassicalCalibrator`, for ``evaluate.run_methods``."""

    method = "upright"
    checkpoint = None
    precision = None

    def __init__(self, vfov_deg: float = 60.0, options: PreprocessOptions | None = None):
        self.vfov = math.radians(float(vfov_deg))
        self.options = options or PreprocessOptions()

    def prepare(self, image) -> LoadedImage:
        return as_loaded_image(image, self.options.max_side)

    def calibrate_prepared(self, prepared: Sequence[LoadedImage]) -> list[Calibration]:
        up = camera.up_from_pitch_roll(0.0, 0.0)
        none = dict(segments_px=np.zeros((0, 4)), vline_scores=None, hline_scores=None, vline_labels=None, hline_labels=None)
        out = []
        for p in prepared:
            f_n = float(camera.focal_normalized_from_vfov(self.vfov, p.width, p.height))
            out.append(calibration_from_geometry(camera.zenith_vp_from_up(up, f_n), camera.horizon_from_up(up, f_n), self.vfov,
                                                 p.width, p.height, method=self.method, **none))
        return out

    def calibrate(self, image) -> Calibration:
        return self.calibrate_prepared([self.prepare(image)])[0]


def build_calibrator(checkpoint: str | PathLike | None = None, method: str | None = None,
                     config: str | ModelConfig | None = None, device: str = "cpu", precision: str = "fp32",
                     options: PreprocessOptions | None = None,
                     refine: bool | RefineParams = False, focal: KnownFocal | None = None,
                     exif_prior: bool = True) -> tuple:
    """The calibration route ``ctrlc calibrate`` takes -> (calibrator, notes); ``notes`` are
    one-line remarks for the user (parameters in backticks).

    ``method``: ``"auto"`` (the default, ``None``): the classical estimator, with the network
    answering where the classical estimator finds too few segments (``auto.AutoCalibrator``; the
    network refines its answer); ``"network"``: the network alone; ``"classical"``: the
    classical estimator alone. The network is ``checkpoint``, else the shipped demo weights
    (``model.shipped.shipped_checkpoint``, a note says so); without either, ``auto`` is the
    classical estimator (a note says so) and ``network`` an error. ``options`` default to
    ``PreprocessOptions()``; a network takes the input size and line slots of its model
    (:func:`model_options`). ``refine``: the network route's line-score refinement (auto's network
    always refines; the classical estimator has its own). ``focal``: a :class:`KnownFocal` for
    every route. ``exif_prior``: the classical estimator (alone or in auto) centres its FoV prior
    on a file's EXIF focal (``classical_calibrate``), and auto's network takes that focal as its
    own (``KnownFocal(exif=True)``, where the file has a usable one). Auto with the shipped weights
    on the CPU in fp32 loads them when an image first needs the network; weights, a device or a precision the caller names are checked at once.

    Raises ValueError (one line) for an impossible request (``method="network"`` without any
    weights, CUDA without a GPU) and :class:`CheckpointLoadError` for unusable weights.
    """
    notes: list[str] = []
    method = method or "auto"
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    options = options or PreprocessOptions()
    if method == "classical":
        if checkpoint:
            notes.append(f"`method=classical`: ignoring `checkpoint={checkpoint}`")
        ignored = [f"`{k}={v}`" for k, v, default in (("device", device, "cpu"), ("precision", precision, "fp32")) if v != default]
        ignored += ["`refine`"] if refine else []
        if ignored:
            notes.append(f"{' and '.join(ignored)} apply to the network only; ignored by the classical estimator")
        return ClassicalCalibrator(options, focal=focal, exif_prior=exif_prior), notes
    from .auto import AutoCalibrator

    shipped_default = not checkpoint
    if not checkpoint:
        from .model import shipped as _shipped  # no torch until a network answers

        shipped = _shipped.shipped_checkpoint()
        if shipped is not None:
            checkpoint = str(shipped)
            notes.append(_shipped.shipped_note(shipped) if method == "network" else
                         f"auto: the classical estimator answers, the shipped demo network {shipped.name} where it finds "
                         "too few segments (`checkpoint` for other weights)")
            if config is not None:
                notes.append("`config` applies to a `checkpoint`; the shipped weights use their own config")
                config = None
        elif method == "network":
            raise ValueError(f"`method=network` needs `checkpoint=PATH` (the shipped demo weights "
                             f"weights/{_shipped.SHIPPED_CHECKPOINT_NAME} are not in this install)")
        else:
            notes.append("auto: no network weights given (`checkpoint`) and no shipped demo weights found; "
                         "the classical estimator answers alone")
            return AutoCalibrator(None, options, focal=focal, exif_prior=exif_prior), notes
    def network(route_refine, route_focal=focal):
        import torch

        from .model.checkpoint import load_model
        from .network_calibrator import Calibrator, model_options

        if device == "cuda" and not torch.cuda.is_available():
            raise ValueError("`device=cuda` requested but CUDA is not available")
        model, _ = load_model(checkpoint, config)
        return Calibrator(model, device=device, precision=precision, checkpoint=checkpoint,
                          options=model_options(model.config, options), copy_model=False, refine=route_refine, focal=route_focal)

    if method == "network":
        calibrator = network(refine)
        return calibrator, notes + calibrator.notes
    # auto's network answers where the lines are too few to estimate a focal: a usable EXIF focal is its focal
    auto_focal = focal if focal is not None or not exif_prior else KnownFocal(exif=True)
    if shipped_default and device == "cpu" and precision == "fp32":  # loaded when an image first needs it:
        # the classical answers need no torch (weights, a device or a precision the user named are checked now)
        return AutoCalibrator(options=options, focal=focal, exif_prior=exif_prior, make_network=lambda: network(refine or True, auto_focal),
                              checkpoint=str(checkpoint)), notes
    calibrator = network(refine or True, auto_focal)
    return AutoCalibrator(calibrator, options, focal=focal, exif_prior=exif_prior), notes + calibrator.notes


# ---------------------------------------------------------------------------------------------
# Many files
# ---------------------------------------------------------------------------------------------


@dataclass
class PathResult:
    """One input of :func:`calibrate_paths`: its path, and either a :class:`Calibration` with
    the image it came from (the working copy, for overlays) or a one-line ``error``."""

    path: str
    calibration: Calibration | None = None
    image: LoadedImage | None = None
    error: str | None = None

    @property
    def ok(self) -> bool:
        return self.error is None


def calibrate_paths(inputs: Iterable, calibrator: "Calibrator | ClassicalCalibrator",
                    batch_size: int = 1) -> Iterator[PathResult]:
    """Calibrate files one by one or in batches of ``batch_size`` network forwards, yielding one
    :class:`PathResult` per input IN INPUT ORDER. ``inputs`` are paths or ``(path, error)``
    pairs (``imageio.expand_inputs``: an entry with an error fails as it is). A bad image, or a
    batch whose forward fails, gives results with ``error`` set; the rest carries on."""
    if batch_size < 1:
        raise ValueError("batch_size must be at least 1")
    pending: list[PathResult] = []  # waiting for a forward (image set) or failed meanwhile (error set)
    prepared: list = []

    def flush() -> Iterator[PathResult]:
        try:
            cals = iter(calibrator.calibrate_prepared(prepared)) if prepared else iter(())
            problem = None
        except Exception as err:  # one failing batch must not stop the run
            problem = f"network failed: {type(err).__name__}: {err}"
        for r in pending:
            if r.error is None:
                if problem:
                    r.error, r.image = f"{r.path}: {problem}", None
                else:
                    r.calibration = next(cals)
                    r.calibration.image = r.path
            yield r
        pending.clear()
        prepared.clear()

    for item in inputs:
        path, problem = (item if isinstance(item, tuple) else (item, None))
        path = str(path)
        if problem:
            pending.append(PathResult(path, error=problem))
        else:
            try:
                loaded = load_image(path, calibrator.options.max_side)
                prepared.append(calibrator.prepare(loaded))
                pending.append(PathResult(path, image=loaded))
            except ImageError as err:
                pending.append(PathResult(path, error=str(err)))
            except MemoryError:
                pending.append(PathResult(path, error=f"{path}: out of memory"))
            except Exception as err:  # keep going past any single bad image
                pending.append(PathResult(path, error=f"{path}: {type(err).__name__}: {err}"))
        if len(prepared) >= batch_size or not prepared:
            yield from flush()
    yield from flush()


__all__ = [
    "Calibration", "Calibrator", "CheckpointLoadError", "ClassicalCalibrator", "FeatureGrid", "ImageError",
    "Inspection", "KnownFocal", "METHODS", "PathResult", "RefineParams", "UprightCalibrator", "build_calibrator",
    "calibrate_paths", "classical_calibrate", "model_options",
]  # Calibrator, CheckpointLoadError, FeatureGrid, Inspection, model_options: imported (with torch) on first use
