"""The network route of single-image calibration: a CTRL-C network -> :class:`Calibration`.

``Calibrator`` wraps a CTRL-C network (``ctrlc_core.model``) with the official inference pipeline
(``preprocess.py``, shared with training). This is the only calibration module that imports
torch; ``calibrate.py`` (routes, the classical estimator, many files) imports it only when a
network answers, so the classical route starts without torch.

Outputs: the network predicts the zenith VP (``zvp``), the vertical FoV (``fovy``, radians) and
the horizon line (``hl``) with separate heads. As in the official evaluation (``test.py``:
``compute_up_vector(pred_zvp, pred_fovy)`` for the up vector, pitch and roll;
``compute_hl_np(pred_hl)`` for the horizon error), **pitch and roll come from the zenith VP and
the FoV** (``camera.pitch_roll_from_zenith_vp``) and **the horizon comes from the horizon
head**. The two heads are not forced to agree; ``extras["horizon_pitch_deg"]``,
``extras["horizon_roll_deg"]`` (pitch and roll implied by the horizon head with the same FoV) and
``extras["zenith_horizon_angle_deg"]`` (angle between the two up vectors) show how far they
disagree.

Line outputs: the network gives every line token a vertical (zenith) and a horizontal logit.
Sampling draws with replacement, so a segment can fill several slots; identical tokens give
identical outputs (no positional part), so each distinct segment is reported once. An image
without any segment still gets the network's image-only answer, with
``extras["line_status"] == "no_lines"`` (``"few_lines"`` below :data:`FEW_LINES`).

Precision: ``precision="bf16"`` runs under ``torch.autocast(device, dtype=torch.bfloat16)`` on a
rewritten copy of the network (``fastpath.prepare_for_inference``: frozen batch norms folded into
the convolutions, backbone weights cast to bfloat16 once, channels-last backbone; the transformer
keeps its residual stream, layer norms and attention projections in float32 and runs only its
feed-forward blocks and attention products in bfloat16; line embedding and heads in float32).
Where the device has no bf16 kernels (``precision.bf16_support``), ``bf16`` and ``mixed`` run as
``fp32``: ``Calibrator.precision`` and every result's ``precision`` say what ran,
``Calibrator.notes`` says why. Everything runs under ``torch.inference_mode()``.

Refinement: ``Calibrator(..., refine=True)`` refits the zenith VP and the horizon to the network's
own line scores (``refine.py``: weighted robust least squares over the lines it scores vertical,
the classical horizontal-VP search over the lines it scores horizontal) and keeps the network's
answer where that support is weak; ``Calibration.refined`` says which. :meth:`Calibrator.calibrate_layers`
gives every decoder layer's :class:`Calibration` from one forward without attention.

:meth:`Calibrator.inspect` returns what the attention inspector shows: every decoder layer's
outputs, per-head attention, the line-slot -> segment mapping and the feature grid's place in
the image (:class:`Inspection`).
"""

from __future__ import annotations

import contextlib
import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from os import PathLike

import cv2
import numpy as np
import torch

from .calibration import Calibration, KnownFocal, calibration_from_geometry, with_known_focal
from .fastpath import PRECISIONS, prepare_for_inference
from .model import CTRLC, ModelConfig
from .model.checkpoint import load_model
from .model.ctrlc import NUM_QUERY_TOKENS, QUERY_NAMES
from .precision import resolve_precision
from .preprocess import PreprocessOptions, Prepared, preprocess
from .refine import DEFAULT_REFINE, RefineParams, refine_calibration

FEW_LINES = 3  # fewer distinct segments than this: extras["line_status"] == "few_lines"


# ---------------------------------------------------------------------------------------------
# Inspection data
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class FeatureGrid:
    """Where the encoder's ``h x w`` feature grid lies in the ORIGINAL image.

    The network input is ``input_size`` (W_in, H_in) pixels, of which ``content_size`` (W_c, H_c)
    (top-left aligned) hold the image (all of it unless the input keeps the aspect ratio and pads);
    the image is ``image_size`` (W, H) original pixels. Cell (i, j) covers input pixels
    ``[j W_in / w, (j + 1) W_in / w) x [i H_in / h, (i + 1) H_in / h)`` (the backbone's stride).
    """

    shape: tuple[int, int]
    input_size: tuple[int, int]
    content_size: tuple[int, int]
    image_size: tuple[int, int]

    @property
    def cell_size_px(self) -> tuple[float, float]:
        """(width, height) of one cell in original image pixels."""
        (h, w), (wi, hi), (wc, hc), (W, H) = self.shape, self.input_size, self.content_size, self.image_size
        return wi / w * W / wc, hi / h * H / hc

    def cell_bounds_px(self) -> np.ndarray:
        """(h, w, 4) ``[x0, y0, x1, y1]`` of every cell in original image pixels (cells over the
        padding of an aspect-keeping input lie beyond the image)."""
        (h, w), (cw, ch) = self.shape, self.cell_size_px
        x0 = np.arange(w) * cw
        y0 = np.arange(h) * ch
        xx, yy = np.meshgrid(x0, y0)
        return np.stack([xx, yy, xx + cw, yy + ch], axis=-1)

    def to_image(self, values: np.ndarray, size: tuple[int, int] | None = None, interpolation: str = "nearest") -> np.ndarray:
        """(..., h, w) values on the grid -> (..., H', W') float32 resampled onto the image (or onto
        a scaled copy of ``size`` (W', H')); ``interpolation`` "nearest" (one value per cell) or
        "linear" (between cell centres)."""
        values = np.asarray(values, dtype=np.float32)
        h, w = self.shape
        lead = values.shape[:-2]
        W, H = self.image_size
        wo, ho = (W, H) if size is None else (int(size[0]), int(size[1]))
        cw, ch = self.cell_size_px
        gx = ((np.arange(wo) + 0.5) * (W / wo) / cw).astype(np.float32)
        gy = ((np.arange(ho) + 0.5) * (H / ho) / ch).astype(np.float32)
        if interpolation == "nearest":
            mx, my = np.floor(gx), np.floor(gy)
            flag = cv2.INTER_NEAREST
        elif interpolation == "linear":
            mx, my = gx - 0.5, gy - 0.5
            flag = cv2.INTER_LINEAR
        else:
            raise ValueError(f"interpolation must be 'nearest' or 'linear', got {interpolation!r}")
        map_x = np.broadcast_to(mx[None, :], (ho, wo)).astype(np.float32)
        map_y = np.broadcast_to(my[:, None], (ho, wo)).astype(np.float32)
        flat = values.reshape(-1, h, w)
        out = np.stack([cv2.remap(m, map_x, map_y, flag, borderMode=cv2.BORDER_REPLICATE) for m in flat])
        return out.reshape(lead + (ho, wo))


@dataclass
class Inspection:
    """Everything inside the network for one image (numpy, float32 / float64).

    calibration: the final :class:`Calibration` (what :meth:`Calibrator.calibrate` returns).
    layer_calibrations: one :class:`Calibration` per decoder layer, from that layer's heads and
        line scores (the last equals ``calibration``).
    layers: per decoder layer, layer first: ``zvp`` (L, 3), ``fovy`` (L,) radians, ``hl`` (L, 3),
        ``vline`` / ``hline`` (L, N) sigmoid probabilities per line slot.
    attention: per head, layer first like ``layers``, with T = 3 + N tokens in
        ``model.ctrlc.TOKEN_ORDER`` (zenith, FoV, horizon queries, then the N line slots):
        ``dec_self`` (L, heads, T, T) target by source, ``dec_cross`` (L, heads, T, h, w);
        ``enc_self`` (L_enc, heads, h, w, h, w) only with ``encoder_attention=True``.
    prepared: the network inputs (pixels, line slots, ``index`` = the slot -> segment mapping
        into ``prepared.segments_px``, -1 on padding).
    grid: the feature grid's place in the image (:class:`FeatureGrid`).
    query_names: ``QUERY_NAMES``; num_queries: 3.
    """

    calibration: Calibration
    layer_calibrations: list
    layers: dict
    attention: dict
    prepared: Prepared
    grid: FeatureGrid
    query_names: tuple = QUERY_NAMES
    num_queries: int = NUM_QUERY_TOKENS

    @property
    def num_layers(self) -> int:
        return len(self.layer_calibrations)

    @property
    def slot_segment(self) -> np.ndarray:
        """(N,) the row of ``prepared.segments_px`` in each line slot, -1 on padding."""
        return self.prepared.index

    def query_index(self, query: str | int) -> int:
        """Token index of a query given by name (``"zenith"``, ``"fov"``, ``"horizon"``) or index."""
        return QUERY_NAMES.index(query) if isinstance(query, str) else int(query)

    def cross_attention(self, token: str | int, layer: int = -1, head: int | None = None) -> np.ndarray:
        """(h, w) cross-attention of one token (a query name or a token index) at one layer,
        one head or (``head=None``) averaged over heads."""
        a = self.attention["dec_cross"][layer, :, self.query_index(token)]
        return a.mean(0) if head is None else a[head]

    def query_to_lines(self, query: str | int, layer: int = -1, head: int | None = None) -> np.ndarray:
        """(N,) decoder self-attention from a query to each line slot (0 on padding)."""
        a = self.attention["dec_self"][layer, :, self.query_index(query), self.num_queries:]
        return a.mean(0) if head is None else a[head]


# ---------------------------------------------------------------------------------------------
# The network route
# ---------------------------------------------------------------------------------------------


def model_options(config: ModelConfig, options: PreprocessOptions | None = None) -> PreprocessOptions:
    """``options`` (default ``PreprocessOptions()``) with the network input size and the number
    of line slots the model was trained with (``config.input_size``, ``config.max_lines``)."""
    options = options or PreprocessOptions()
    return dataclasses.replace(options, input_size=tuple(config.input_size), num_lines=config.max_lines)


def _unique_slots(index: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Positions of the first slot of each distinct segment, in segment order."""
    valid = np.flatnonzero(mask & (index >= 0))
    if len(valid) == 0:
        return valid
    _, first = np.unique(index[valid], return_index=True)
    return valid[first]


def _numpy(t: torch.Tensor) -> np.ndarray:
    return t.detach().float().cpu().numpy().astype(np.float64)


_HEADS = ("zvp", "fovy", "hl", "vline", "hline")


def _layer_arrays(layers: dict) -> dict[str, np.ndarray]:
    """The model's per-layer outputs -> float64 numpy, layer first: zvp (L,B,3), fovy (L,B)
    radians, hl (L,B,3), vline / hline (L,B,N) sigmoid probabilities."""
    return {"zvp": _numpy(layers["zvp"]), "fovy": _numpy(layers["fovy"])[..., 0], "hl": _numpy(layers["hl"]),
            "vline": _numpy(layers["vline_logits"].float().sigmoid())[..., 0],
            "hline": _numpy(layers["hline_logits"].float().sigmoid())[..., 0]}


def line_status(num_segments: int) -> str:
    """``"no_lines"`` (the answer is the network's from the image alone), ``"few_lines"`` (fewer
    than :data:`FEW_LINES` distinct segments) or ``"ok"``."""
    return "no_lines" if num_segments == 0 else "few_lines" if num_segments < FEW_LINES else "ok"


def line_score_confidence(segments_px: np.ndarray, vline: np.ndarray, hline: np.ndarray, width: int, height: int,
                          focal_known: bool = False) -> float:
    """The network answer's confidence in [0, 1], defined as the classical estimator's
    (``classical.result.confidence_from_evidence``) on the network's own line classes: the
    zenith's evidence 1 - exp(-L_v / 2) times 0.5 + 0.5 (1 - exp(-L_h / 2)), L_v / L_h the
    normalized length of the segments it scores vertical / horizontal (score > 0.5), times the
    focal factor: 1 when the focal is known (``focal_known``), else ``PRIOR_FOCAL_FACTOR`` (0.5),
    the classical estimator's factor for its FoV prior. The network's focal is regressed, and
    measured that way it is about as trustworthy as the prior's: without the factor its
    confidences were not comparable with the classical route's (docs/BENCHMARKS.md, "What the
    confidence says"). Where the refinement then resolves the focal from the segments, it raises
    the factor to the horizon search's (``refine.refine_calibration``). A ranking, not a probability."""
    from .classical.result import LENGTH_SCALE, PRIOR_FOCAL_FACTOR
    from .lines import normalize_segments, segment_lengths

    if len(segments_px) == 0:
        return 0.0
    lengths = segment_lengths(normalize_segments(np.asarray(segments_px, np.float64), width, height))
    grow = lambda length: 1.0 - float(np.exp(-float(length) / LENGTH_SCALE))  # noqa: E731
    focal = 1.0 if focal_known else PRIOR_FOCAL_FACTOR
    return grow(lengths[np.asarray(vline) > 0.5].sum()) * (0.5 + 0.5 * grow(lengths[np.asarray(hline) > 0.5].sum())) * focal


class Calibrator:
    """CTRL-C inference: image(s) -> :class:`Calibration`.

    Args:
        model: a :class:`CTRLC` network (not modified; a rewritten copy runs the inference).
        device: ``"cpu"`` or ``"cuda"`` (or a torch.device).
        precision: ``"fp32"`` (default), ``"bf16"`` (autocast fast path, see the module doc) or
            ``"mixed"`` (bf16 backbone, float32 transformer: closer to fp32, ~40 ms slower). Where
            the device has no bf16 kernels both run as ``"fp32"``: ``self.precision`` is what runs,
            ``self.requested_precision`` what was asked, ``self.notes`` one line on why.
        checkpoint: path the weights came from (reported in the results).
        options: :class:`PreprocessOptions`; default :func:`model_options` (the model's input size
            and number of line slots).
        channels_last: backbone memory format (default: True; both precisions are faster with it).
        fold_bn: fold the frozen batch norms into the convolutions (default True; exact in fp32).
        copy_model: rewrite a copy of ``model`` (default); False rewrites ``model`` itself and
            saves one copy of the weights in memory (``from_checkpoint`` does this).
        refine: refit the zenith VP and the horizon to the network's own line scores
            (``refine.refine_calibration``; True for the default :class:`RefineParams`, or the
            parameters). Every result, per-layer ones included, says whether it is ``refined``.
        focal: a :class:`KnownFocal`: the FoV head's output is replaced by it, and pitch, roll
            and up follow from the predicted zenith VP with that focal (``focal_source`` "given"
            or "exif"); the horizon head is kept.
    """

    method = "network"

    def __init__(self, model: CTRLC, device: str | torch.device = "cpu", precision: str = "fp32",
                 checkpoint: str | PathLike | None = None, options: PreprocessOptions | None = None,
                 channels_last: bool = True, fold_bn: bool = True, copy_model: bool = True,
                 refine: bool | RefineParams = False, focal: KnownFocal | None = None):
        if precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
        if not isinstance(model, CTRLC):
            raise TypeError(f"expected a CTRLC network, got {type(model).__name__}")
        self.device = torch.device(device)
        if self.device.type == "cuda" and not torch.cuda.is_available():
            raise ValueError("device 'cuda' requested but CUDA is not available")
        self.requested_precision = precision
        self.precision, note = resolve_precision(precision, self.device.type)  # what runs: fp32 without bf16 kernels
        self.notes: list[str] = [note] if note else []
        self.checkpoint = None if checkpoint is None else str(checkpoint)
        self.config = model.config
        self.options = options or model_options(model.config)
        self.refine = (DEFAULT_REFINE if refine is True else refine) or None
        self.focal = focal
        self.net = prepare_for_inference(model, self.precision, channels_last=channels_last, fold_bn=fold_bn,
                                         copy=copy_model).to(self.device)

    @classmethod
    def from_checkpoint(cls, path: str | PathLike, config: str | ModelConfig | None = None,
                        device: str | torch.device = "cpu", precision: str = "fp32", **kwargs) -> "Calibrator":
        """Load our or an official checkpoint (``torch.load(path, map_location="cpu",
        weights_only=True)["model"]``, strictly) and wrap it. Raises :class:`CheckpointLoadError`
        (one line) for unreadable files and checkpoints of another architecture."""
        model, _ = load_model(path, config)
        kwargs.setdefault("copy_model", False)
        if "options" not in kwargs:
            kwargs["options"] = model_options(model.config)
        return cls(model, device=device, precision=precision, checkpoint=path, **kwargs)

    # -- running the network -------------------------------------------------------------------

    def _autocast(self):
        if self.precision in ("bf16", "mixed"):
            return torch.autocast(self.device.type, dtype=torch.bfloat16)
        return contextlib.nullcontext()

    def _run(self, prepared: Sequence[Prepared], attention: bool, layers: bool = False):
        pix = torch.from_numpy(np.stack([p.pixels for p in prepared])).to(self.device)
        lines = torch.from_numpy(np.stack([p.lines for p in prepared])).to(self.device)
        mask = torch.from_numpy(np.stack([p.mask for p in prepared])).to(self.device)
        image_mask = None
        if any(p.image_mask.any() for p in prepared):
            image_mask = torch.from_numpy(np.stack([p.image_mask for p in prepared])).to(self.device)
        with torch.inference_mode(), self._autocast():
            return self.net(pix, lines, mask, image_mask=image_mask, return_layers=attention or layers,
                            return_attention=attention)

    def forward(self, prepared: Sequence[Prepared], layers: bool = False) -> dict[str, np.ndarray]:
        """Batched forward of preprocessed images -> float64 numpy ``zvp`` (B,3), ``fovy`` (B,),
        ``hl`` (B,3), ``vline`` and ``hline`` probabilities (B,N). With ``layers``, every decoder
        layer's instead, layer first: (L,B,3), (L,B), (L,B,3), (L,B,N), (L,B,N) (no attention is
        computed; the last layer is the output)."""
        out = self._run(prepared, attention=False, layers=layers)
        if layers:
            return _layer_arrays(out.layers)
        return {"zvp": _numpy(out.zvp), "fovy": _numpy(out.fovy)[:, 0], "hl": _numpy(out.hl),
                "vline": _numpy(out.vline_logits.float().sigmoid())[..., 0],
                "hline": _numpy(out.hline_logits.float().sigmoid())[..., 0]}

    def _result(self, p: Prepared, zvp, fovy, hl, vline, hline) -> Calibration:
        slots = _unique_slots(p.index, p.mask)
        v, h = vline[slots], hline[slots]
        extras = {"num_segments_detected": int(len(p.segments_px)), "num_line_slots": int(p.mask.sum()),
                  "line_status": line_status(len(slots))}
        if self.precision != self.requested_precision:
            extras["precision_requested"] = self.requested_precision
        cal = calibration_from_geometry(
            zvp, hl, fovy, p.width, p.height,
            segments_px=p.segments_px[p.index[slots]], vline_scores=v, hline_scores=h,
            vline_labels=(v > 0.5).astype(np.int8), hline_labels=(h > 0.5).astype(np.int8),
            method="network", checkpoint=self.checkpoint, precision=self.precision, image=p.path, extras=extras)
        cal = _apply_focal(cal, self.focal)
        cal.confidence = line_score_confidence(cal.segments_px, v, h, p.width, p.height, focal_known=cal.focal_source != "estimated")
        return refined_with_focal(cal, self.refine, None)  # the refinement may raise the confidence's focal factor

    def prepare(self, image) -> Prepared:
        """Preprocess one image (path, array or LoadedImage) with this calibrator's options.
        Raises :class:`ImageError` for unusable images."""
        return preprocess(image, self.options)

    def calibrate_prepared(self, prepared: Sequence[Prepared]) -> list[Calibration]:
        """Preprocessed images -> one batched forward -> one :class:`Calibration` each."""
        if not prepared:
            return []
        out = self.forward(prepared)
        return [self._result(p, *(out[k][i] for k in _HEADS)) for i, p in enumerate(prepared)]

    def calibrate_layers(self, prepared: Sequence[Prepared]) -> list[list[Calibration]]:
        """Preprocessed images -> one batched forward -> per image, one :class:`Calibration` per
        decoder layer (``extras["decoder_layer"]``; the last is what ``calibrate_prepared``
        returns). The cheap path to the per-layer table: no attention is computed."""
        if not prepared:
            return []
        out = self.forward(prepared, layers=True)
        return [self._layer_results(p, {k: v[:, i] for k, v in out.items()}) for i, p in enumerate(prepared)]

    def _layer_results(self, p: Prepared, lay: dict) -> list[Calibration]:
        cals = [self._result(p, *(lay[k][i] for k in _HEADS)) for i in range(len(lay["zvp"]))]
        for i, c in enumerate(cals):
            c.extras["decoder_layer"] = i
        return cals

    def calibrate(self, image) -> Calibration:
        """One image (path, (H, W[, C]) array or LoadedImage) -> :class:`Calibration`.
        Raises :class:`ImageError` for unusable images."""
        return self.calibrate_batch([image])[0]

    def calibrate_batch(self, images: Sequence) -> list[Calibration]:
        """Several images in ONE batched forward (all are resized to the same input size).
        Raises :class:`ImageError` at the first unusable image (use :func:`calibrate_paths` to
        carry on past bad images)."""
        return self.calibrate_prepared([self.prepare(im) for im in images])

    def inspect(self, image, encoder_attention: bool = False) -> Inspection:
        """One image (path, array, LoadedImage or :class:`Prepared`) -> :class:`Inspection`:
        every decoder layer's outputs and per-head attention (the explicit attention path, in
        float32 for every precision). Raises :class:`ImageError` for unusable images."""
        p = image if isinstance(image, Prepared) else self.prepare(image)
        out = self._run([p], attention=True)
        lay = {k: v[:, 0] for k, v in _layer_arrays(out.layers).items()}
        per_layer = self._layer_results(p, lay)
        keys = ("dec_self", "dec_cross") + (("enc_self",) if encoder_attention else ())
        attention = {k: out.attention[k][:, 0].float().cpu().numpy() for k in keys}
        h, w = attention["dec_cross"].shape[-2:]
        hi, wi = p.pixels.shape[1:]
        if p.image_mask.any():
            content = (int((~p.image_mask).any(axis=0).sum()), int((~p.image_mask).any(axis=1).sum()))
        else:
            content = (int(wi), int(hi))
        grid = FeatureGrid((int(h), int(w)), (int(wi), int(hi)), content, (p.width, p.height))
        final = self._result(p, *(lay[k][-1] for k in _HEADS))
        return Inspection(final, per_layer, lay, attention, p, grid)



def refined_with_focal(cal: Calibration, refine: RefineParams | None, focal: KnownFocal | None) -> Calibration:
    """A network calibration with the known focal (if any) in place of its FoV, then refined
    (``refine``, if given) at that FoV: the refinement then searches the horizontal VPs about the
    known FoV and keeps it (``fov_mode="network"``), and a horizon it takes from the refined
    zenith's polar is the polar at the known focal."""
    out = _apply_focal(cal, focal)
    return out if refine is None else refine_calibration(out, refine)  # which keeps a known focal


def _apply_focal(cal: Calibration, focal: KnownFocal | None) -> Calibration:
    """A network calibration with the known focal (``with_known_focal``), or as it is."""
    if focal is None:
        return cal
    f, source, note = focal.resolve(cal.width, cal.height, cal.image)
    if f is None:
        cal.extras["focal_note"] = note
        return cal
    out = with_known_focal(cal, f, source)
    if note:
        out.extras["focal_note"] = note
    return out


__all__ = ["Calibrator", "FEW_LINES", "FeatureGrid", "Inspection", "line_status", "model_options", "refined_with_focal"]
