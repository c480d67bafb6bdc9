"""Validation during a run: the fixed validation samples (:func:`build_val_set`), one pass of
the network over them (:func:`validate_model` -> the flat metrics of ``EvalInfo`` and per-sample,
per-layer outputs) and the hooks' previews of the first few (:func:`sample_previews`). The
metrics come from ``evaluate.evaluate_predictions``, as ``ctrlc evaluate`` computes them."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from .. import camera
from .. import metrics as M
from ..calibration import Calibration
from ..data.dataset import CalibrationDataset, SampleError, collate
from ..data.formats import DatasetFormatError
from ..evaluate import evaluate_predictions
from ..losses import CTRLCCriterion, LossWeights
from ..model import CTRLC
from .config import TrainConfig
from .events import SamplePreview
from .previews import preview_calibration
from .run_folder import RunLog

TERM_NAMES = tuple(LossWeights().by_name())  # loss_zvp, loss_fovy, loss_hl, loss_vline_ce, loss_hline_ce, loss_consistency


def to_device(batch: dict, device: torch.device) -> dict:
    """A collated batch with its tensors on ``device``."""
    return {k: (v.to(device, non_blocking=True) if isinstance(v, torch.Tensor) else v) for k, v in batch.items()}


def forward(model, batch: dict, precision: str, device: torch.device):
    """The network on a collated batch (autocast for bf16)."""
    image_mask = batch["image_mask"] if bool(batch["image_mask"].any()) else None
    with torch.autocast(device.type, dtype=torch.bfloat16, enabled=precision == "bf16"):
        return model(batch["image"], batch["lines"], batch["line_mask"], image_mask=image_mask)



@dataclass
class ValSet:
    """Prepared validation samples (the records, the dataset samples) and their batches."""

    records: list
    samples: list

    def batches(self, size: int, limit: int | None = None):
        samples = self.samples[:limit] if limit else self.samples
        for i in range(0, len(samples), size):
            yield i, collate(samples[i:i + size])


def build_val_set(cfg: TrainConfig, sources: list, val_lists: list, log: RunLog) -> ValSet:
    """The fixed validation samples: ``val_size`` per synthetic / panorama source of ``data``
    (reserved scene seeds, crops of held-out panoramas) and the first ``val_size`` of each ``val`` list. Samples
    that cannot be used are left out with a note. The first ``preview_samples`` keep their image."""
    records = []
    if cfg.val_size > 0:
        for source in sources:
            if source.kind != "list":  # training lists never validate
                records.extend(source.val_records(cfg.val_size))
        for source in val_lists:
            records.extend(source.val_records(cfg.val_size))
    data = CalibrationDataset([], cfg.dataset_options(), cfg.seed)
    kept, samples = [], []
    for k, rec in enumerate(records):
        try:
            s = data.load_record(rec, np.random.default_rng([cfg.seed, 99, k]), k)
        except (SampleError, DatasetFormatError) as err:
            log.note(f"validation: left out {rec.name or rec.image_path}: {err}")
            continue
        s["sample_id"] = rec.name or str(rec.image_path)
        if len(samples) >= cfg.preview_samples:
            s.pop("org_img", None)
        rec.image = None  # the sample holds what is needed
        kept.append(rec)
        samples.append(s)
    return ValSet(kept, samples)


def _layer_arrays(out, i: int) -> dict:
    """Per-layer numpy outputs of sample ``i`` of a batch: zvp (L,3), fovy (L,), hl (L,3), vline/hline (L,N)."""
    lay = out.layers
    f = lambda t: t.detach().float().cpu().numpy()  # noqa: E731
    return {"zvp": f(lay["zvp"][:, i]), "fovy": f(lay["fovy"][:, i, 0]), "hl": f(lay["hl"][:, i]),
            "vline": f(lay["vline_logits"][:, i, :, 0].sigmoid()), "hline": f(lay["hline_logits"][:, i, :, 0].sigmoid())}


def _calibration(layers: dict, layer: int, sample: dict) -> Calibration:
    h, w = sample["org_size"]
    return preview_calibration(layers, layer, w, h, sample["sample_id"])


@torch.no_grad()
def validate_model(model: CTRLC, val: ValSet, cfg: TrainConfig, device: torch.device, criterion: CTRLCCriterion,
                   limit: int | None = None, precision: str | None = None) -> tuple[dict, list]:
    """Run ``model`` (eval mode, no grad) over the validation samples (the first ``limit``) in
    ``precision`` (default ``cfg.precision``) -> (flat metrics of :class:`EvalInfo`, per-sample
    per-layer arrays). A full pass (no ``limit``) of a run with ``line_dropout`` also answers
    every sample with no line token:
    ``no_lines_horizon_auc``, ``no_lines_up_error_deg_median``, ``no_lines_fov_error_deg_median``
    (final layer), what the network gets from the image alone."""
    precision = precision or cfg.precision
    was_training = model.training
    model.eval()
    per_sample, losses, without_lines = [], [], []
    try:
        for _, batch in val.batches(max(1, cfg.batch_size), limit):
            batch = to_device(batch, device)
            out = forward(model, batch, precision, device)
            total, terms = criterion(out, batch)
            n = len(batch["sample_id"])
            losses.append((n, float(total), {k: float(v) for k, v in terms.items() if k in TERM_NAMES}))
            per_sample.extend(_layer_arrays(out, i) for i in range(n))
            if cfg.line_dropout > 0 and limit is None:
                blind = forward(model, {**batch, "line_mask": torch.zeros_like(batch["line_mask"])}, precision, device)
                without_lines.extend(_layer_arrays(blind, i) for i in range(n))
    finally:
        model.train(was_training)
    samples, records = val.samples[: len(per_sample)], val.records[: len(per_sample)]
    n_layers = len(per_sample[0]["zvp"]) if per_sample else 0
    metrics: dict = {"n": len(per_sample)}
    for layer in range(n_layers):
        preds = [_calibration(a, layer, s) for a, s in zip(per_sample, samples)]
        # line accuracy comes from the samples' own labels below, intervals are not logged
        summary = evaluate_predictions(preds, records, line_labels=False, intervals=False).summary
        metrics[f"layer{layer}/horizon_auc"] = summary["horizon_auc"]
        metrics[f"layer{layer}/up_error_deg_median"] = summary["up_error_deg"]["median"]
    if per_sample:
        metrics["horizon_auc"] = summary["horizon_auc"]
        metrics["horizon_error_median"] = summary["horizon_error"]["median"]
        for key in ("up", "zenith", "pitch", "roll", "fov"):
            for stat in ("mean", "median"):
                metrics[f"{key}_error_deg_{stat}"] = summary[f"{key}_error_deg"][stat]
        for name in ("vline", "hline"):
            scores = np.concatenate([a[name][-1][s["line_mask"].numpy()] for a, s in zip(per_sample, samples)])
            labels = np.concatenate([s[f"{name}_labels"].numpy()[s["line_mask"].numpy()] for s in samples])
            metrics[f"{name}_accuracy"] = M.line_classification_accuracy(scores, labels)["accuracy"]
        if without_lines:
            preds = [_calibration(a, -1, s) for a, s in zip(without_lines, samples)]
            blind = evaluate_predictions(preds, records, line_labels=False, intervals=False).summary
            metrics["no_lines_horizon_auc"] = blind["horizon_auc"]
            for key in ("up", "fov"):
                metrics[f"no_lines_{key}_error_deg_median"] = blind[f"{key}_error_deg"]["median"]
        count = sum(n for n, _, _ in losses)
        metrics["loss"] = sum(n * t for n, t, _ in losses) / count
        for key in losses[0][2]:
            metrics[key] = sum(n * t[key] for n, _, t in losses) / count
    return metrics, per_sample


def sample_previews(val: ValSet, per_sample: list, limit: int) -> list:
    """:class:`SamplePreview` of the first ``limit`` validation samples."""
    out = []
    for a, s, rec in list(zip(per_sample, val.samples, val.records))[:limit]:
        h, w = s["org_size"]
        cam = camera.CameraGeometry(w, h, rec.pitch, rec.roll, rec.vfov) if None not in (rec.pitch, rec.roll, rec.vfov) else None
        out.append(SamplePreview(
            sample_id=s["sample_id"], image=s.get("org_img"), width=w, height=h, camera=cam,
            zenith_vp=rec.zenith_vp, horizon=rec.horizon, layers=a, segments_px=s["org_segs_px"],
            line_mask=s["line_mask"].numpy(), vline_labels=s["vline_labels"].numpy(), hline_labels=s["hline_labels"].numpy(),
            calibration=_calibration(a, -1, s)))
    return out


__all__ = ["TERM_NAMES", "ValSet", "build_val_set", "forward", "sample_previews", "to_device", "validate_model"]
