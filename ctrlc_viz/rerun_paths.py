"""Every Rerun entity path and timeline of the two apps, written down once, and the
AnnotationContext of the line classes (colours from :mod:`ctrlc_viz.colors`).

Everything drawn on the image is nested under ``image`` so that overlays share its pixel frame;
the Gaussian sphere lives under ``sphere`` (camera frame: x right, y down, z forward).
"""

from __future__ import annotations

import functools

import rerun as rr

from . import colors

# timelines
STAGE = "stage"  # the label stepper's steps (1..9; in dataset mode 10 * frame + step)
FRAME = "frame"  # the image index when an app runs over many images
LAYER = "layer"  # the attention inspector's decoder layer (in multi-image runs 100 * frame + layer)

# the image and its overlays (both apps)
IMAGE = "image"
SEGMENTS = "image/segments"  # one batched LineStrips2D of every segment, re-coloured per stage
LINES = "image/lines"  # the line equations drawn across the image
CANDIDATES = "image/candidates"  # pairwise intersections (clamped to the view, see VP_LABELS)
# The horizon and zenith VP: ``gt`` when they are ground truth, ``estimate`` when they come from
# ``ctrlc calibrate`` (a plain image: NOT ground truth), ``pred`` for a decoder layer's prediction.
HORIZON = "image/horizon"  # image/horizon/{gt,estimate,pred}
ZENITH = "image/zenith"  # image/zenith/{gt,estimate,pred}: the VP, or a clamped marker towards it
VP1 = "image/vps/vp1"
VP2 = "image/vps/vp2"
TRUE_VPS = "image/vps/true"  # true horizontal VPs of synthetic scenes and York Urban

# the Gaussian sphere (stepper): unit directions K^-1 v seen from the camera
SPHERE = "sphere"
SPHERE_GRID = "sphere/grid"
SPHERE_CANDIDATES = "sphere/candidates"
SPHERE_VPS = "sphere/vps"  # pseudo VPs
SPHERE_TRUE_VPS = "sphere/true_vps"
SPHERE_ZENITH = "sphere/zenith"
SPHERE_HORIZON = "sphere/horizon"  # the great circle of directions perpendicular to up

# attention inspector
# image/attention carries the feature grid's scale (one grid cell -> its pixels of the image);
# below it, heat maps of one pixel per cell: <query>/mean, <query>/head_<k>, lines/rank_<r>
ATTENTION = "image/attention"
LINE_ATTENTION = "image/attention/lines"
LINE_TOKENS = "image/line_tokens"  # the segments of the line tokens whose heat maps are shown
SELF_ATTENTION = "image/self_attention"  # image/self_attention/<query>: query -> line tokens
SCORES = "image/scores"  # image/scores/vertical, image/scores/horizontal
COLOUR_SCALE = "image/colour_scale"  # the inferno bar under the image (its own scale and place)
COLOUR_SCALE_LABELS = "image/colour_scale_labels"  # its ends, "low" and "high" (in image pixels)
TOKEN_OUTLINE = "image/token_outline"  # the dark rim under the line tokens' segments, shared by the views above
CROSS_TENSOR = "attention/cross"  # Tensor (head, query, y, x)

# the training monitor (ctrlc train --rerun): loss terms, lrs and speed on the step timeline,
# validation metrics on the epoch timeline (and at their step), the preview samples with overlays
STEP = "step"  # optimizer steps
EPOCH = "epoch"  # completed epochs (full validation passes)
TRAIN_LOSS = "train/loss"  # train/loss/total and train/loss/<term> (the final decoder layer)
TRAIN_LAYERS = "train/layers"  # train/layers/<term>/layer_<i> (every decoder layer)
TRAIN_LR = "train/lr"  # train/lr/lr, train/lr/lr_backbone
TRAIN_SPEED = "train/images_per_s"
VAL_METRICS = "val/metrics"  # val/metrics/<unit group>/<name>: see val_metric_path
VAL_SAMPLES = "val/samples"  # val/samples/<k>: a preview image; below it horizon/, zenith/, segments
VAL_SAMPLE_ERRORS = "val/sample_errors"  # markdown: the preview samples' errors at each preview
TRAIN_LEGEND = "train/legend"  # markdown: the plots' colours
# val_metric_path's groups, one unit each
VAL_MEDIAN_DEG, VAL_MEAN_DEG = f"{VAL_METRICS}/median_deg", f"{VAL_METRICS}/mean_deg"
VAL_RATES, VAL_LOSS = f"{VAL_METRICS}/rate", f"{VAL_METRICS}/loss"
VAL_HORIZON_ERROR, VAL_LAYERS = f"{VAL_METRICS}/horizon_error", f"{VAL_METRICS}/layers"
VAL_OTHER = f"{VAL_METRICS}/other"  # a metric of no known unit: in the recording, in no plot

TEXT = "text"  # the markdown panel
METRICS = "metrics"  # scalars: metrics/<name>


def horizon_path(kind: str, image: str = IMAGE) -> str:
    """``image/horizon/<kind>``, kind in {"gt", "estimate", "pred"} (below another image entity
    with ``image``)."""
    return f"{image}/horizon/{kind}"


def zenith_path(kind: str, image: str = IMAGE) -> str:
    """``image/zenith/<kind>``, kind in {"gt", "estimate", "pred"}."""
    return f"{image}/zenith/{kind}"


def val_sample_path(k: int) -> str:
    """``val/samples/<k>``: the k-th preview image of a training run."""
    return f"{VAL_SAMPLES}/{k}"


def val_metric_path(name: str) -> str:
    """A validation metric's entity, grouped by unit so that each plot shows one: angles
    (``*_deg_median``, ``*_deg_mean``), rates in [0, 1] (``horizon_auc``, ``*_accuracy``, and the
    image-only ``no_lines_horizon_auc``; the other ``no_lines_*`` under ``other``), losses,
    the horizon error (a fraction of the image height); ``layer<i>/<name>`` under
    ``layers/<name>/layer_<i>``."""
    if name.startswith("layer") and "/" in name:
        layer, metric = name.split("/", 1)
        return f"{VAL_LAYERS}/{metric}/layer_{layer[len('layer'):]}"
    if name.startswith("no_lines_") and name != "no_lines_horizon_auc":  # image-only errors: in the recording
        return f"{VAL_OTHER}/{name}"
    if name.endswith("_deg_median"):
        return f"{VAL_MEDIAN_DEG}/{name}"
    if name.endswith("_deg_mean"):
        return f"{VAL_MEAN_DEG}/{name}"
    if name in ("horizon_auc", "no_lines_horizon_auc") or name.endswith("_accuracy"):
        return f"{VAL_RATES}/{name}"
    if name.startswith("loss"):
        return f"{VAL_LOSS}/{name}"
    if name.startswith("horizon_error"):
        return f"{VAL_HORIZON_ERROR}/{name}"
    return f"{VAL_OTHER}/{name}"


def train_loss_path(term: str, layer: int | None = None) -> str:
    """``train/loss/<term>`` (``total``, or a term of the final layer), or with ``layer``
    ``train/layers/<term>/layer_<i>``."""
    return f"{TRAIN_LOSS}/{term}" if layer is None else f"{TRAIN_LAYERS}/{term}/layer_{layer}"


def attention_path(query: str, head: int | None = None) -> str:
    """``image/attention/<query>/mean`` (head None) or ``.../head_<k>``."""
    return f"{ATTENTION}/{query}/" + ("mean" if head is None else f"head_{head}")


def line_attention_path(rank: int) -> str:
    return f"{LINE_ATTENTION}/rank_{rank}"


def self_attention_path(query: str) -> str:
    return f"{SELF_ATTENTION}/{query}"


def score_path(kind: str) -> str:
    return f"{SCORES}/{kind}"


def metric_path(name: str) -> str:
    return f"{METRICS}/{name}"


@functools.cache
def annotation_context() -> rr.AnnotationContext:
    """The line classes (vertical, horizontal, its VP 1 / VP 2 parts, neither, ignored)."""
    return rr.AnnotationContext([rr.AnnotationInfo(id=i, label=name, color=rgb) for i, (name, rgb) in colors.LINE_CLASSES.items()])
