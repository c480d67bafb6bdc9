"""What the engine hands its hooks and returns: plain data, shapes and units documented.

Hooks are objects with any of ``on_step(StepInfo)``, ``on_eval(EvalInfo)`` and
``on_checkpoint(CheckpointInfo)``; :func:`~ctrlc_core.train.engine.train` returns a
:class:`TrainResult`. Nothing here imports torch, so viewers and the preview store can read these
types without the engine.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..camera import CameraGeometry
from ..calibration import Calibration


@dataclass
class StepInfo:
    """After an optimizer step (every ``log_every`` steps). step: optimizer steps so far (all
    epochs); epoch, step_in_epoch (steps done in this epoch), steps_per_epoch; loss: the
    weighted total, terms: every unweighted loss term (``loss_zvp`` = last decoder layer,
    ``loss_zvp_0`` = layer 0, ...), both averaged over the steps since the last call and over
    ranks; lr: {"lr", "lr_backbone"} the last step used; images_per_s over all ranks (data loading included);
    data_wait: the fraction of that time spent waiting for the data loader; world_size."""

    step: int
    epoch: int
    step_in_epoch: int
    steps_per_epoch: int
    loss: float
    terms: dict
    lr: dict
    images_per_s: float
    data_wait: float
    world_size: int


@dataclass
class SamplePreview:
    """One fixed validation sample and what the network makes of it now (numpy, CPU).

    sample_id: how to find it again (``data.sources``); image: (H, W, 3) uint8 RGB, the working
    copy the lines were detected on (original size unless above ``max_side``); width, height:
    ORIGINAL size in pixels. Ground truth: camera: ``CameraGeometry`` (pitch, roll, vfov in
    radians) or None where the source has no full camera (e.g. horizon-only lists); zenith_vp
    (3,) and horizon (3,) normalized homogeneous, or None. Per decoder layer (L layers, last =
    final): layers["zvp"] (L, 3) unit VP, layers["fovy"] (L,) radians, layers["hl"] (L, 3) unit
    line, all normalized coordinates of the original image; layers["vline"], layers["hline"]
    (L, N) sigmoid scores of the N line slots. segments_px: (N, 4) the slot's segment
    [x0, y0, x1, y1] in original pixels (zeros on padding); line_mask: (N,) bool valid slots;
    vline_labels, hline_labels: (N,) int8 ground-truth classes (1 converges, 0 does not,
    -1 ignored). calibration: the final layer's :class:`Calibration` (pitch, roll, FoV,
    horizon in pixels; the ``ctrlc calibrate`` result)."""

    sample_id: str
    image: np.ndarray
    width: int
    height: int
    camera: CameraGeometry | None
    zenith_vp: np.ndarray | None
    horizon: np.ndarray | None
    layers: dict
    segments_px: np.ndarray
    line_mask: np.ndarray
    vline_labels: np.ndarray
    hline_labels: np.ndarray
    calibration: Calibration


@dataclass
class EvalInfo:
    """After a validation pass. full: True before the first step and at epoch ends (all
    validation samples), False for the cheap previews every ``preview_every`` steps (the
    preview samples only). metrics: flat
    {name: float}: ``horizon_auc`` (0..1), ``up_error_deg_median`` / ``_mean``, the same for
    zenith, pitch, roll and FoV (degrees), ``horizon_error_median`` (/H), ``vline_accuracy``,
    ``hline_accuracy`` (0..1), ``loss`` and its terms, ``layer{i}/horizon_auc`` and
    ``layer{i}/up_error_deg_median`` per decoder layer, ``n``; samples: up to 8
    :class:`SamplePreview`, always the same ones, in the same order."""

    step: int
    epoch: int
    full: bool
    metrics: dict
    samples: list


@dataclass
class CheckpointInfo:
    """After a checkpoint was written. path; reason: "periodic", "epoch", "best", "interrupted",
    "final"; step, epoch; metrics: the latest validation metrics (may be empty)."""

    path: Path
    reason: str
    step: int
    epoch: int
    metrics: dict


@dataclass
class TrainResult:
    """What :func:`train` returns (on rank 0; other ranks get the same without metrics). status:
    "done", "interrupted", "max_steps" or "time_limit"; checkpoint: ``last.pth``."""

    status: str
    step: int
    epoch: int
    run_dir: Path
    checkpoint: Path | None
    metrics: dict


__all__ = ["CheckpointInfo", "EvalInfo", "SamplePreview", "StepInfo", "TrainResult"]
