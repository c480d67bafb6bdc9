"""Single-image calibration: image in, pitch / roll / FoV / horizon / zenith VP out.

``Calibrator`` wraps a CTRL-C network (``ctrlc_core.model``) with the official inference
pipeline; ``classical_calibrate`` wraps the weight-free estimator (``ctrlc_core.classical``). Both
return a :class:`Calibration`.

Pipeline of the network route (official ``datasets/*_dataset.py`` + ``test.py`` of
jwlee-vcl/CTRL-C, and this project's ``data/dataset.py`` used for training):

1. The image is read as RGB. Images larger than ``max_side`` px (default 2048) are processed
   on a downscaled working copy (JPEGs are decoded directly at 1/2, 1/4 or 1/8 size); every
   output is still in ORIGINAL pixel coordinates and normalized with the original size.
2. The network input is the image resized to ``input_size`` (512x512, aspect not kept, OpenCV
   bilinear, as official), scaled to [0, 1] and ImageNet-normalized.
3. LSD segments (``ctrlc_core.lines``) of at least ``min_length_px`` (10) original pixels, in
   normalized coordinates of the original image, length-weighted sampled to ``num_lines`` (512)
   with a validity mask (seeded; the official code used the global numpy RNG), turned into unit
   lines ``p0 x p1``. The structure tensor (and its order) is applied inside the network, per
   the model config.
4. Outputs: the network predicts the zenith VP (``zvp``), the vertical FoV (``fovy``, radians)
   and the horizon line (``hl``) with separate heads. As in the official evaluation
   (``test.py``: ``compute_up_vector(pred_zvp, pred_fovy)`` for the up vector, pitch and roll;
   ``compute_hl_np(pred_hl)`` for the horizon error), **pitch and roll come from the zenith VP and
   the FoV** (``camera.pitch_roll_from_zenith_vp``) and **the horizon comes from the horizon head**.
   The two heads are not forced to agree; ``extras["horizon_pitch_deg"]``,
   ``extras["horizon_roll_deg"]`` (pitch and roll implied by the horizon head with the same FoV)
   and ``extras["zenith_horizon_angle_deg"]`` (angle between the two up vectors) show how far
   they disagree.

Line outputs: the network gives every line token a vertical (zenith) and a horizontal logit.
Sampling draws with replacement, so a segment can fill several slots; identical tokens give
identical outputs (no positional part), so each distinct segment is reported once.

Fast path: ``precision="bf16"`` runs under ``torch.autocast(device, dtype=torch.bfloat16)`` on a
rewritten copy of the network (``fastpath.prepare_for_inference``: frozen batch norms folded into
the convolutions, backbone weights cast to bfloat16 once, channels-last backbone; the transformer
keeps its residual stream, layer norms and attention projections in float32 and runs only its
feed-forward blocks and attention products in bfloat16; line embedding and heads in float32);
the attention always uses ``scaled_dot_product_attention`` because no attention maps are asked
for. Everything runs under ``torch.inference_mode()``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path

import cv2
import numpy as np
import torch

from . import camera
from . import lines as L
from .fastpath import PRECISIONS, prepare_for_inference
from .imagefile import truncation_problem
from .model import CTRLC, CheckpointError, ModelConfig, get_config, load_official_state_dict
from .model.official import read_checkpoint

IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], np.float32)

MAX_SIDE_PX = 2048  # images with a longer side are processed on a downscaled working copy
MIN_SIDE_PX = 32  # smaller images carry no usable line geometry: clear error
MAX_PIXELS = 400_000_000  # larger images (e.g. decompression bombs) are refused before decoding
CHECKPOINT_FORMAT = "ctrlc-checkpoint-v1"
METHODS = ("network", "classical")


class ImageError(ValueError):
    """An image that cannot be calibrated. The message is one line and starts with the path."""


class CheckpointLoadError(ValueError):
    """A checkpoint that cannot be used (unreadable or of another architecture). One line.
    ``detail`` holds the full :class:`CheckpointError` text when there is one."""

    def __init__(self, message: str, detail: str = ""):
        super().__init__(message)
        self.detail = detail


# ---------------------------------------------------------------------------------------------
# Result
# ---------------------------------------------------------------------------------------------


@dataclass
class Calibration:
    """The calibration of one image. Degrees and pixels at this interface (``_deg``, ``_px``),
    the origin of pixel coordinates is the top-left corner of the ORIGINAL image.

    pitch_deg, roll_deg: official convention (``camera.py``; positive pitch looks up, positive
        roll raises the right end of the horizon), from the zenith VP and the FoV.
    vfov_deg: vertical field of view; focal_px: ``H / (2 tan(vfov / 2))``.
    zenith_vp_px: (2,) [x, y] pixels, or None when the VP is at infinity (|w| < 1e-9).
    horizon_px: (2, 2) ``[[0, y_left], [width, y_right]]``.
    up: (3,) unit up vector in the camera frame (from the zenith VP and the FoV).
    zenith_vp: (3,) unit homogeneous VP, normalized coordinates, oriented so that w >= 0.
    horizon: (3,) unit homogeneous line, normalized coordinates, oriented so that b >= 0.
    width, height: original image size in pixels.
    segments_px: (N, 4) ``[x0, y0, x1, y1]`` pixel segments that were classified.
    vline_scores, hline_scores: (N,) sigmoid probabilities of the vertical (zenith) and horizontal
        classifiers; for the classical method the hard 0/1 assignments.
    vline_labels, hline_labels: (N,) int8, 1 = the line belongs to the class (score > 0.5), else 0.
    method: "network" or "classical"; checkpoint: path of the weights or None.
    precision: "fp32" / "bf16" / "mixed" for the network, None for the classical method.
    extras: method-specific details (JSON-ready), e.g. ``num_segments_detected``.
    """

    pitch_deg: float
    roll_deg: float
    vfov_deg: float
    focal_px: float
    zenith_vp_px: np.ndarray | None
    horizon_px: np.ndarray
    up: np.ndarray
    zenith_vp: np.ndarray
    horizon: np.ndarray
    width: int
    height: int
    segments_px: np.ndarray
    vline_scores: np.ndarray
    hline_scores: np.ndarray
    vline_labels: np.ndarray
    hline_labels: np.ndarray
    method: str
    checkpoint: str | None = None
    precision: str | None = None
    image: str | None = None
    extras: dict = field(default_factory=dict)

    @property
    def pitch(self) -> float:
        """Pitch in radians."""
        return math.radians(self.pitch_deg)

    @property
    def roll(self) -> float:
        """Roll in radians."""
        return math.radians(self.roll_deg)

    @property
    def vfov(self) -> float:
        """Vertical FoV in radians."""
        return math.radians(self.vfov_deg)

    def to_json_dict(self, include_lines: bool = False) -> dict:
        """A JSON-ready dict (finite floats or None, no numpy types).

        Always: image, width, height, pitch_deg, roll_deg, vfov_deg, focal_px, horizon_px,
        zenith_vp_px, up, zenith_vp, horizon, method, checkpoint, precision, num_lines,
        num_vertical_lines, num_horizontal_lines and the extras. With ``include_lines`` also
        segments_px, vline_scores, hline_scores, vline_labels, hline_labels.
        """
        out = {
            "image": self.image,
            "width": int(self.width),
            "height": int(self.height),
            "pitch_deg": self.pitch_deg,
            "roll_deg": self.roll_deg,
            "vfov_deg": self.vfov_deg,
            "focal_px": self.focal_px,
            "horizon_px": self.horizon_px,
            "zenith_vp_px": self.zenith_vp_px,
            "up": self.up,
            "zenith_vp": self.zenith_vp,
            "horizon": self.horizon,
            "method": self.method,
            "checkpoint": self.checkpoint,
            "precision": self.precision,
            "num_lines": int(len(self.segments_px)),
            "num_vertical_lines": int(np.sum(self.vline_labels == 1)),
            "num_horizontal_lines": int(np.sum(self.hline_labels == 1)),
        }
        for k, v in self.extras.items():
            out.setdefault(k, v)
        if include_lines:
            out.update(segments_px=self.segments_px, vline_scores=self.vline_scores, hline_scores=self.hline_scores,
                       vline_labels=self.vline_labels, hline_labels=self.hline_labels)
        return _jsonable(out)


def _jsonable(x):
    """numpy / torch scalars and arrays -> Python; non-finite floats -> None."""
    if isinstance(x, Mapping):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.bool_, bool)):
        return bool(x)
    if isinstance(x, (np.integer, int)):
        return int(x)
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(float(x)) else None
    if isinstance(x, (Path, PathLike)):
        return str(x)
    return x


# ---------------------------------------------------------------------------------------------
# Images
# ---------------------------------------------------------------------------------------------


@dataclass
class LoadedImage:
    """A decoded image. ``rgb`` (h, w, 3) uint8 is the working copy (downscaled when the original
    is larger than ``max_side``); ``width`` x ``height`` is the ORIGINAL size in pixels."""

    rgb: np.ndarray
    width: int
    height: int
    path: str | None = None

    @property
    def factor(self) -> tuple[float, float]:
        """(fx, fy): original pixels per working pixel."""
        return self.width / self.rgb.shape[1], self.height / self.rgb.shape[0]


def _check_container(path: Path, data_head: bytes, tail: bytes) -> None:
    """Reject truncated JPEG / PNG files before decoding (``imagefile.truncation_problem``)."""
    problem = truncation_problem(path, data_head, tail)
    if problem:
        raise ImageError(f"{path}: {problem}")


@contextlib.contextmanager
def _pillow_open(path: Path):
    """``PIL.Image.open`` without Pillow's decompression-bomb limit and warnings (the size is
    checked against ``MAX_PIXELS`` here). Raises ImportError without Pillow."""
    from PIL import Image

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        old = Image.MAX_IMAGE_PIXELS
        Image.MAX_IMAGE_PIXELS = None
        try:
            with Image.open(path) as im:
                yield im
        finally:
            Image.MAX_IMAGE_PIXELS = old


def _image_size(path: Path) -> tuple[int, int] | None:
    """(width, height) from the file header without decoding, or None if unknown."""
    try:
        with _pillow_open(path) as im:
            return im.size
    except Exception:
        return None


def load_image(path: str | PathLike, max_side: int = MAX_SIDE_PX) -> LoadedImage:
    """Read an image file as RGB, with clear one-line errors.

    Missing files, directories, non-images, truncated JPEG/PNG files, images smaller than
    ``MIN_SIDE_PX`` or larger than ``MAX_PIXELS`` raise :class:`ImageError`. Images whose long
    side exceeds ``max_side`` are returned as a working copy no larger than about ``max_side``
    (JPEGs are decoded at 1/2, 1/4 or 1/8 size by libjpeg, then resized with INTER_AREA), so a
    12000 x 9000 photo never needs its full-size decode in memory. Other large formats (PNG,
    TIFF, ...) are decoded once by Pillow and box-reduced before anything else is allocated.
    """
    p = Path(path)
    if not p.exists():
        raise ImageError(f"{p}: file not found")
    if not p.is_file():
        raise ImageError(f"{p}: not a file")
    size = p.stat().st_size
    if size == 0:
        raise ImageError(f"{p}: empty file")
    with open(p, "rb") as fh:
        head = fh.read(16)
        fh.seek(max(0, size - 4096))
        tail = fh.read()
    _check_container(p, head, tail)
    wh = _image_size(p)
    if wh is not None:
        w, h = wh
        if w * h > MAX_PIXELS:
            raise ImageError(f"{p}: image too large ({w}x{h} px > {MAX_PIXELS // 1_000_000} Mpx)")
    if wh is not None and not head.startswith(b"\xff\xd8") and max_side and max(wh) > 2 * max_side:
        rgb = _load_reduced_with_pillow(p, max_side)  # OpenCV's PNG decoder needs ~2x the image
        if rgb is not None:
            w, h = wh if (rgb.shape[1] > rgb.shape[0]) == (wh[0] > wh[1]) else (wh[1], wh[0])
            _check_size(int(w), int(h), p)
            return LoadedImage(_downscale(rgb, max_side), int(w), int(h), str(p))
    flag = cv2.IMREAD_COLOR
    if wh is not None and head.startswith(b"\xff\xd8") and max(wh) > 2 * max_side:
        reduce = max(r for r in (1, 2, 4, 8) if max(wh) / r >= max_side)
        flag = {1: cv2.IMREAD_COLOR, 2: cv2.IMREAD_REDUCED_COLOR_2, 4: cv2.IMREAD_REDUCED_COLOR_4,
                8: cv2.IMREAD_REDUCED_COLOR_8}[reduce]
    data = np.fromfile(p, dtype=np.uint8)
    bgr = cv2.imdecode(data, flag)  # EXIF orientation applied, as cv2.imread (official, training)
    del data
    if bgr is None:
        raise ImageError(f"{p}: not a readable image")
    if bgr.ndim == 2:
        bgr = cv2.cvtColor(bgr, cv2.COLOR_GRAY2BGR)
    if wh is None or flag == cv2.IMREAD_COLOR:
        wh = (bgr.shape[1], bgr.shape[0])
    elif (bgr.shape[1] > bgr.shape[0]) != (wh[0] > wh[1]):  # rotated by its EXIF orientation
        wh = (wh[1], wh[0])
    width, height = int(wh[0]), int(wh[1])
    _check_size(width, height, p)
    bgr = _downscale(bgr, max_side)  # before the colour conversion: no second full-size copy
    return LoadedImage(np.ascontiguousarray(bgr[..., ::-1]), width, height, str(p))


def _load_reduced_with_pillow(path: Path, max_side: int) -> np.ndarray | None:
    """A large non-JPEG image decoded by Pillow (one full-size buffer, where OpenCV's PNG
    decoder holds two) and box-reduced by an integer factor to a long side >= ``max_side``;
    EXIF orientation applied as ``cv2.imread`` does. RGB uint8, or None if Pillow cannot."""
    try:
        from PIL import ImageOps

        with _pillow_open(path) as im:
            if im.getexif().get(0x0112, 1) != 1:  # EXIF orientation (a copy only then)
                im = ImageOps.exif_transpose(im)
            if im.mode != "RGB":
                im = im.convert("RGB")
            factor = max(1, max(im.size) // max_side)
            if factor > 1:
                im = im.reduce(factor)
            return np.asarray(im, dtype=np.uint8).copy()
    except Exception:
        return None


def _check_size(width: int, height: int, name) -> None:
    if min(width, height) < MIN_SIDE_PX:
        raise ImageError(f"{name}: image too small to calibrate ({width}x{height} px; need at least "
                         f"{MIN_SIDE_PX} px per side)")


def _downscale(rgb: np.ndarray, max_side: int) -> np.ndarray:
    h, w = rgb.shape[:2]
    if max_side and max(h, w) > max_side:
        s = max_side / max(h, w)
        rgb = cv2.resize(rgb, (max(1, round(w * s)), max(1, round(h * s))), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(rgb)


def to_rgb_u8(image: np.ndarray) -> np.ndarray:
    """``lines.to_rgb_u8`` with its shape error as an ``ImageError``."""
    try:
        return L.to_rgb_u8(image)
    except ValueError as err:
        raise ImageError(str(err)) from err


def as_loaded_image(image, max_side: int = MAX_SIDE_PX) -> LoadedImage:
    """A path, an RGB array or a :class:`LoadedImage` -> :class:`LoadedImage`."""
    if isinstance(image, LoadedImage):
        return image
    if isinstance(image, (str, PathLike)):
        return load_image(image, max_side)
    rgb = to_rgb_u8(image)
    h, w = rgb.shape[:2]
    _check_size(w, h, "image")
    return LoadedImage(_downscale(rgb, max_side), w, h, None)


# ---------------------------------------------------------------------------------------------
# Preprocessing (the official pipeline)
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PreprocessOptions:
    """input_size (W, H) of the network (official INPUT_WIDTH/HEIGHT 512); num_lines (official
    NUM_INPUT_LINES 512); min_length_px (official MIN_LINE_LENGTH 10, original pixels);
    lsd_scale: ``lines.detect_segments_px`` scale on the working copy (1.0 as this project's
    training pipeline; see the note in ``docs/CALIBRATE.md``); max_side: working-copy limit in
    pixels; seed of the line sampling."""

    input_size: tuple[int, int] = (512, 512)
    num_lines: int = L.DEFAULT_NUM_SAMPLES
    min_length_px: float = L.DEFAULT_MIN_LENGTH_PX
    lsd_scale: float = 1.0
    max_side: int = MAX_SIDE_PX
    seed: int = 0


@dataclass
class Prepared:
    """One preprocessed image: ``pixels`` (3, H_in, W_in) float32 normalized; ``lines`` (N, 3)
    float32 unit normalized lines; ``mask`` (N,) bool valid slots; ``index`` (N,) int64 row of
    ``segments_px`` per slot (-1 = padding); ``segments_px`` (M, 4) all detected segments in
    original pixels; width, height original size; path or None."""

    pixels: np.ndarray
    lines: np.ndarray
    mask: np.ndarray
    index: np.ndarray
    segments_px: np.ndarray
    width: int
    height: int
    path: str | None


def network_pixels(rgb: np.ndarray, input_size: tuple[int, int] = (512, 512)) -> np.ndarray:
    """(h, w, 3) uint8 RGB -> (3, H_in, W_in) float32: resized (OpenCV bilinear, aspect not kept),
    /255, ImageNet mean/std, as the official ``cv2.resize`` + ``ToTensor`` + ``Normalize``."""
    resized = cv2.resize(rgb, tuple(int(v) for v in input_size))
    pix = (resized.astype(np.float32) / 255.0 - IMAGENET_MEAN) / IMAGENET_STD
    return np.ascontiguousarray(pix.transpose(2, 0, 1))


def detect_segments(loaded: LoadedImage, options: PreprocessOptions = PreprocessOptions()) -> np.ndarray:
    """LSD on the working copy -> (M, 4) float64 segments in ORIGINAL pixels, each at least
    ``options.min_length_px`` original pixels long."""
    fx, fy = loaded.factor
    segs = L.detect_segments_px(loaded.rgb, scale=options.lsd_scale,
                                min_length_px=options.min_length_px / max(fx, fy)).astype(np.float64)
    segs *= np.array([fx, fy, fx, fy])
    return segs[L.segment_lengths(segs) > options.min_length_px] if max(fx, fy) > 1 else segs


def preprocess(image, options: PreprocessOptions = PreprocessOptions()) -> Prepared:
    """Image (path, array or LoadedImage) -> network inputs (:class:`Prepared`)."""
    loaded = as_loaded_image(image, options.max_side)
    segs_px = detect_segments(loaded, options)
    segs = L.normalize_segments(segs_px, loaded.width, loaded.height)
    sampled, mask, index = L.sample_segments(segs, options.num_lines, seed=np.random.default_rng(options.seed))
    lines = L.segments_to_lines(sampled).astype(np.float32)
    return Prepared(network_pixels(loaded.rgb, options.input_size), lines, mask, index, segs_px,
                    loaded.width, loaded.height, loaded.path)


# ---------------------------------------------------------------------------------------------
# Checkpoints
# ---------------------------------------------------------------------------------------------


def save_checkpoint(model: CTRLC, path: str | PathLike, **extra) -> None:
    """Save ``model`` in this project's format: ``{"format", "config", "model"}`` (+ ``extra``),
    readable with ``torch.load(weights_only=True)``; ``model`` is the official-key state dict."""
    payload = {"format": CHECKPOINT_FORMAT, "config": dataclasses.asdict(model.config),
               "model": model.state_dict(), **extra}
    torch.save(payload, path)


def _config_from_official_cfg(cfg: Mapping) -> ModelConfig | None:
    """The official yacs config (rebuilt as nested dicts) -> ModelConfig, or None."""
    try:
        m = cfg["MODELS"]
        t = m["TRANSFORMER"]
        kw = dict(backbone=str(m["BACKBONE"]), hidden_dim=int(t["HIDDEN_DIM"]), nheads=int(t["NHEADS"]),
                  enc_layers=int(t["ENC_LAYERS"]), dec_layers=int(t["DEC_LAYERS"]),
                  dim_feedforward=int(t["DIM_FEEDFORWARD"]), dropout=float(t["DROPOUT"]),
                  pre_norm=bool(t["PRE_NORM"]), num_queries=int(t["NUM_QUERIES"]),
                  use_structure_tensor=bool(m.get("USE_STRUCTURE_TENSOR", True)))
    except (KeyError, TypeError, ValueError):
        return None
    return get_config("paper", **kw, structure_tensor_order="official")  # ValueError: bad values


def _config_from_ours(d: Mapping) -> ModelConfig:
    fields = {f.name for f in dataclasses.fields(ModelConfig)}
    unknown = sorted(set(d) - fields)
    if unknown:
        raise CheckpointLoadError(f"checkpoint config has unknown fields: {', '.join(unknown)}")
    return ModelConfig(**dict(d))


def _listing(items: list[str], limit: int = 5) -> str:
    more = f", ... ({len(items) - limit} more)" if len(items) > limit else ""
    return ", ".join(items[:limit]) + more


def _summary(err: CheckpointError) -> str:
    """One line naming the first few keys of each kind (the full list is the error's ``detail``)."""
    parts = []
    if err.missing:
        parts.append(f"{len(err.missing)} missing key(s): {_listing(list(err.missing))}")
    if err.unexpected:
        parts.append(f"{len(err.unexpected)} unexpected key(s): {_listing(list(err.unexpected))}")
    if err.mismatched:
        shapes = [f"{k} {tuple(a)} vs {tuple(b)}" for k, a, b in err.mismatched]
        parts.append(f"{len(err.mismatched)} shape mismatch(es) (checkpoint vs model): {_listing(shapes)}")
    if not parts:
        parts.append(str(err).splitlines()[-1].strip())
    return "; ".join(parts)


def load_model(path: str | PathLike, config: str | ModelConfig | None = None) -> tuple[CTRLC, str]:
    """Load a checkpoint (ours or official) into a new CTRLC in eval mode, strictly.

    The architecture is, in order: ``config`` (a name or ModelConfig) if given; the ``config``
    entry of our checkpoints; the ``cfg`` entry of official checkpoints; else ``paper``.
    Returns ``(model, description of the config)``.

    Raises:
        CheckpointLoadError: one line; unreadable file, or a state dict of another architecture.
    """
    p = Path(path)
    if not p.is_file():
        raise CheckpointLoadError(f"{p}: checkpoint not found")
    try:
        obj = read_checkpoint(p)
    except Exception as err:  # torch raises many types for non-checkpoints
        first = str(err).strip().splitlines()[0] if str(err).strip() else ""
        raise CheckpointLoadError(f"{p}: not a readable PyTorch checkpoint ({type(err).__name__}: {first[:160]})") from err
    if not isinstance(obj, Mapping):
        raise CheckpointLoadError(f"{p}: not a checkpoint (a {type(obj).__name__}, expected a dict)")
    try:
        if isinstance(config, str):
            cfg, name = get_config(config), config
        elif isinstance(config, ModelConfig):
            cfg, name = config, "given config"
        elif isinstance(obj.get("config"), Mapping):
            cfg, name = _config_from_ours(obj["config"]), "checkpoint config"
        elif isinstance(obj.get("cfg"), Mapping) and _config_from_official_cfg(obj["cfg"]) is not None:
            cfg, name = _config_from_official_cfg(obj["cfg"]), "official checkpoint cfg"
        else:
            cfg, name = get_config("paper"), "paper"
        with torch.device("meta"):
            model = CTRLC(cfg)
    except (ValueError, TypeError) as err:  # a config field of the wrong type or value
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise CheckpointLoadError(f"{p}: invalid model config: {first[:200]}") from err
    # Our own checkpoints store input_line_proj in the order their config names; weights from
    # anywhere else are official and must meet a model in the official structure-tensor order.
    ours = obj.get("format") == CHECKPOINT_FORMAT and name == "checkpoint config"
    try:
        model.to_empty(device="cpu")
        load_official_state_dict(model, obj, require_official_order=not ours)
    except CheckpointError as err:
        raise CheckpointLoadError(f"{p}: checkpoint does not match the {name} architecture "
                                  f"({cfg.backbone}, hidden {cfg.hidden_dim}, {cfg.enc_layers}+{cfg.dec_layers} layers): "
                                  f"{_summary(err)}", detail=str(err)) from err
    return model.eval(), name


# ---------------------------------------------------------------------------------------------
# The calibrator
# ---------------------------------------------------------------------------------------------


def _unique_slots(index: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Positions of the first slot of each distinct segment, in segment order."""
    valid = np.flatnonzero(mask & (index >= 0))
    if len(valid) == 0:
        return valid
    _, first = np.unique(index[valid], return_index=True)
    return valid[first]


def _orient_point(v: np.ndarray) -> np.ndarray:
    v = camera.unit(v)
    return -v if v[2] < 0 else v


def _orient_line(h: np.ndarray) -> np.ndarray:
    h = camera.unit(h)
    return -h if h[1] < 0 else h


def _vp_px(v: np.ndarray, width: int, height: int) -> np.ndarray | None:
    if abs(v[2]) < 1e-9:
        return None
    return camera.normalized_to_pixels(v[:2] / v[2], width, height)


def calibration_from_geometry(zenith_vp: np.ndarray, horizon: np.ndarray, vfov: float, width: int, height: int,
                              **fields) -> Calibration:
    """Fill a :class:`Calibration` from a zenith VP, a horizon (normalized, homogeneous) and a
    vertical FoV (radians); pitch and roll from the zenith VP and the FoV. ``fields`` are the
    remaining Calibration fields (segments, scores, labels, method, ...)."""
    zvp = _orient_point(np.asarray(zenith_vp, np.float64).reshape(3))
    hl = _orient_line(np.asarray(horizon, np.float64).reshape(3))
    vfov = float(vfov)
    focal_n = float(camera.focal_normalized_from_vfov(vfov, width, height))
    up = camera.up_from_zenith_vp(zvp, focal_n)
    pitch, roll = camera.pitch_roll_from_up(up)
    up_h = camera.up_from_horizon(hl, focal_n)
    hp, hr = camera.pitch_roll_from_up(up_h)
    extras = dict(fields.pop("extras", {}) or {})
    extras.setdefault("horizon_pitch_deg", math.degrees(float(hp)))
    extras.setdefault("horizon_roll_deg", math.degrees(float(hr)))
    extras.setdefault("zenith_horizon_angle_deg",
                      math.degrees(math.acos(float(np.clip(abs(up @ up_h), 0.0, 1.0)))))
    return Calibration(
        pitch_deg=math.degrees(float(pitch)), roll_deg=math.degrees(float(roll)), vfov_deg=math.degrees(vfov),
        focal_px=float(camera.focal_px_from_vfov(vfov, height)), zenith_vp_px=_vp_px(zvp, width, height),
        horizon_px=camera.horizon_border_points_px(hl, width, height), up=up, zenith_vp=zvp, horizon=hl,
        width=int(width), height=int(height), extras=extras, **fields)


class Calibrator:
    """CTRL-C inference: image(s) -> :class:`Calibration`.

    Args:
        model: a :class:`CTRLC` network (not modified; a rewritten copy runs the inference).
        device: ``"cpu"`` or ``"cuda"`` (or a torch.device).
        precision: ``"fp32"`` (default), ``"bf16"`` (autocast fast path, see the module doc) or
            ``"mixed"`` (bf16 backbone, float32 transformer: closer to fp32, ~40 ms slower).
        checkpoint: path the weights came from (reported in the results).
        options: :class:`PreprocessOptions`; ``num_lines`` defaults to the model's ``max_lines``.
        channels_last: backbone memory format (default: True; both precisions are faster with it).
        fold_bn: fold the frozen batch norms into the convolutions (default True; exact in fp32).
        copy_model: rewrite a copy of ``model`` (default); False rewrites ``model`` itself and
            saves one copy of the weights in memory (``from_checkpoint`` does this).
    """

    def __init__(self, model: CTRLC, device: str | torch.device = "cpu", precision: str = "fp32",
                 checkpoint: str | PathLike | None = None, options: PreprocessOptions | None = None,
                 channels_last: bool = True, fold_bn: bool = True, copy_model: bool = True):
        if precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
        if not isinstance(model, CTRLC):
            raise TypeError(f"expected a CTRLC network, got {type(model).__name__}")
        self.device = torch.device(device)
        if self.device.type == "cuda" and not torch.cuda.is_available():
            raise ValueError("device 'cuda' requested but CUDA is not available")
        self.precision = precision
        self.checkpoint = None if checkpoint is None else str(checkpoint)
        self.config = model.config
        self.options = options or PreprocessOptions(num_lines=model.config.max_lines)
        self.net = prepare_for_inference(model, precision, channels_last=channels_last, fold_bn=fold_bn,
                                         copy=copy_model).to(self.device)

    @classmethod
    def from_checkpoint(cls, path: str | PathLike, config: str | ModelConfig | None = None,
                        device: str | torch.device = "cpu", precision: str = "fp32", **kwargs) -> "Calibrator":
        """Load our or an official checkpoint (``torch.load(path, map_location="cpu",
        weights_only=True)["model"]``, strictly) and wrap it. Raises :class:`CheckpointLoadError`
        (one line) for unreadable files and checkpoints of another architecture."""
        model, _ = load_model(path, config)
        kwargs.setdefault("copy_model", False)
        return cls(model, device=device, precision=precision, checkpoint=path, **kwargs)

    # -- running the network -------------------------------------------------------------------

    def _autocast(self):
        if self.precision in ("bf16", "mixed"):
            return torch.autocast(self.device.type, dtype=torch.bfloat16)
        return contextlib.nullcontext()

    def forward(self, prepared: Sequence[Prepared]) -> dict[str, np.ndarray]:
        """Batched forward of preprocessed images -> float64 numpy ``zvp`` (B,3), ``fovy`` (B,),
        ``hl`` (B,3), ``vline`` and ``hline`` probabilities (B,N)."""
        pix = torch.from_numpy(np.stack([p.pixels for p in prepared])).to(self.device)
        lines = torch.from_numpy(np.stack([p.lines for p in prepared])).to(self.device)
        mask = torch.from_numpy(np.stack([p.mask for p in prepared])).to(self.device)
        with torch.inference_mode(), self._autocast():
            out = self.net(pix, lines, mask, return_layers=False)
        f = lambda t: t.detach().float().cpu().numpy().astype(np.float64)  # noqa: E731
        return {"zvp": f(out.zvp), "fovy": f(out.fovy)[:, 0], "hl": f(out.hl),
                "vline": f(out.vline_logits.float().sigmoid())[..., 0],
                "hline": f(out.hline_logits.float().sigmoid())[..., 0]}

    def _result(self, p: Prepared, out: dict[str, np.ndarray], i: int) -> Calibration:
        slots = _unique_slots(p.index, p.mask)
        v, h = out["vline"][i, slots], out["hline"][i, slots]
        extras = {"num_segments_detected": int(len(p.segments_px)), "num_line_slots": int(p.mask.sum())}
        return calibration_from_geometry(
            out["zvp"][i], out["hl"][i], out["fovy"][i], p.width, p.height,
            segments_px=p.segments_px[p.index[slots]], vline_scores=v, hline_scores=h,
            vline_labels=(v > 0.5).astype(np.int8), hline_labels=(h > 0.5).astype(np.int8),
            method="network", checkpoint=self.checkpoint, precision=self.precision, image=p.path, extras=extras)

    def prepare(self, image) -> Prepared:
        """Preprocess one image (path, array or LoadedImage) with this calibrator's options.
        Raises :class:`ImageError` for unusable images."""
        return preprocess(image, self.options)

    def calibrate_prepared(self, prepared: Sequence[Prepared]) -> list[Calibration]:
        """Preprocessed images -> one batched forward -> one :class:`Calibration` each."""
        if not prepared:
            return []
        out = self.forward(prepared)
        return [self._result(p, out, i) for i, p in enumerate(prepared)]

    def calibrate(self, image) -> Calibration:
        """One image (path, (H, W[, C]) array or LoadedImage) -> :class:`Calibration`.
        Raises :class:`ImageError` for unusable images."""
        return self.calibrate_batch([image])[0]

    def calibrate_batch(self, images: Sequence) -> list[Calibration]:
        """Several images in ONE batched forward (all are resized to the same input size).
        Raises :class:`ImageError` at the first unusable image (preprocess with ``prepare`` one
        by one to skip bad images, as the CLI does)."""
        return self.calibrate_prepared([self.prepare(im) for im in images])


# ---------------------------------------------------------------------------------------------
# The classical route
# ---------------------------------------------------------------------------------------------


def classical_calibrate(image, seed: int = 0, options: PreprocessOptions | None = None) -> Calibration:
    """The weight-free estimator of ``ctrlc_core.classical`` on the same segments as the network
    route (LSD on the working copy, original pixel coordinates) -> :class:`Calibration` with
    ``method="classical"``. Every detected segment is reported; its labels are the estimator's
    assignments (vertical: the zenith VP; horizontal: one of the horizontal VPs).

    Raises ImportError when ``ctrlc_core.classical`` is not available.
    """
    from . import classical

    options = options or PreprocessOptions()
    loaded = as_loaded_image(image, options.max_side)
    segs_px = detect_segments(loaded, options)
    if hasattr(classical, "estimate_from_lines"):
        est = classical.estimate_from_lines(L.LineSet.from_segments_px(segs_px, loaded.width, loaded.height), seed=seed)
        assignment = np.asarray(getattr(est, "assignment", np.full(len(segs_px), -1)))
    else:  # the described minimal API: estimate(image, seed)
        est = classical.estimate(loaded.rgb, seed=seed)
        assignment = np.full(len(segs_px), -1)
    if len(assignment) != len(segs_px):
        assignment = np.full(len(segs_px), -1)
    v = (assignment == 0).astype(np.int8)
    h = (assignment > 0).astype(np.int8)
    extras = {"num_segments_detected": int(len(segs_px))}
    for key in ("status", "messages", "confidence"):
        if hasattr(est, key):
            extras[f"classical_{key}"] = _jsonable(getattr(est, key))
    cal = calibration_from_geometry(est.zenith_vp, est.horizon, est.vfov, loaded.width, loaded.height,
                                    segments_px=segs_px, vline_scores=v.astype(np.float64), hline_scores=h.astype(np.float64),
                                    vline_labels=v, hline_labels=h, method="classical", checkpoint=None,
                                    precision=None, image=loaded.path, extras=extras)
    # The estimator's own pitch and roll (same convention) are kept when it reports them.
    if hasattr(est, "pitch") and hasattr(est, "roll"):
        cal.pitch_deg, cal.roll_deg = math.degrees(float(est.pitch)), math.degrees(float(est.roll))
    if hasattr(est, "focal_px"):
        cal.focal_px = float(est.focal_px)
    return cal


def classical_available() -> bool:
    """Whether ``ctrlc_core.classical`` can be imported."""
    try:
        from . import classical  # noqa: F401
    except ImportError:
        return False
    return True


__all__ = [
    "Calibration", "Calibrator", "CheckpointLoadError", "ImageError", "LoadedImage", "MAX_SIDE_PX", "METHODS",
    "MIN_SIDE_PX", "PreprocessOptions", "Prepared", "as_loaded_image", "calibration_from_geometry",
    "classical_available", "classical_calibrate", "detect_segments", "load_image", "load_model",
    "network_pixels", "preprocess", "save_checkpoint", "to_rgb_u8",
]
