"""The one place where label classes and their colours are named (RGB, 0-255)."""

from __future__ import annotations

import numpy as np

ZENITH = (66, 135, 245)  # lines converging to the zenith VP
HORIZONTAL_1 = (245, 130, 48)  # lines of the first pseudo horizontal VP
HORIZONTAL_2 = (60, 200, 90)  # lines of the second pseudo horizontal VP
HORIZONTAL = (245, 190, 40)  # horizontal-positive lines not assigned to one VP
NEGATIVE = (150, 150, 150)  # negative for both classifiers
IGNORED = (230, 60, 200)  # inside the ignore band of a classifier
HORIZON = (255, 40, 40)
ZENITH_DIRECTION = (40, 220, 255)

# the camera viewer (apps/camera_viewer.py): one colour per camera, the legend names them
GROUND_TRUTH = (40, 200, 100)  # the true camera: pose, up vector, horizon, zenith ray
PREDICTION = (250, 125, 30)  # the predicted (or slider) camera
HORIZON_PLANE = (110, 160, 235)  # the translucent horizon disc at camera height
GROUND_GRID = (170, 170, 170)
LABEL_ON_LIGHT = (35, 35, 35)  # the text of a label whose marker is white (its box is light)
GT_MARKER = (255, 255, 255)  # ground-truth markers beside estimates (true VPs; GT horizon and zenith in the inspector)
LAYER_PREDICTION = (0, 220, 255)  # a decoder layer's prediction (inspector), drawn against GT_MARKER; no heat-map colour (inferno) is cyan
LINE_TOKEN = (120, 255, 60)  # the inspector's shown line tokens (lime: neither inferno, the prediction's cyan nor the truth's white)
# the inspector's error plots: one colour per error, named in its text panel (its plots show no legend)
ERROR_SERIES = {"up_error_deg": ("up", (220, 50, 50), "red"), "pitch_error_deg": ("pitch", (240, 150, 30), "orange"),
                "roll_error_deg": ("roll", (50, 160, 70), "green"), "fov_error_deg": ("FoV", (60, 110, 230), "blue"),
                "zenith_error_deg": ("zenith", (150, 70, 200), "purple"), "horizon_error": ("horizon", (90, 90, 90), "grey")}
REJECTED = (90, 90, 90)  # greyed-out items: rejected candidates, removed lines

# the training monitor's plots (no legend over the curves: its legend panel names these)
LOSS_SERIES = {"total": ((30, 30, 30), "black"), "loss_zvp": ((66, 135, 245), "blue"), "loss_fovy": ((150, 70, 200), "purple"),
               "loss_hl": ((220, 50, 50), "red"), "loss_vline_ce": ((50, 160, 70), "green"),
               "loss_hline_ce": ((240, 150, 30), "orange"), "loss_consistency": ((140, 90, 40), "brown")}
LR_SERIES = {"lr": ((66, 135, 245), "blue"), "lr_backbone": ((240, 150, 30), "orange")}
RATE_SERIES = {"horizon_auc": ((30, 30, 30), "black"), "vline_accuracy": ((66, 135, 245), "blue"),
               "hline_accuracy": ((240, 150, 30), "orange"), "no_lines_horizon_auc": ((150, 70, 200), "purple")}


def layer_shade(rgb, layer: int, num_layers: int) -> tuple:
    """``rgb`` for decoder layer ``layer`` of ``num_layers``: the first lightest (30% of the colour
    over white), the last the colour itself."""
    a = 1.0 if num_layers <= 1 else 0.3 + 0.7 * layer / (num_layers - 1)
    return tuple(int(round(255 * (1 - a) + c * a)) for c in rgb)

# Line classes (class ids of the Rerun AnnotationContext; 0 is left unused):
# id -> (name, colour). ``line_classes`` assigns them with one priority order.
VERTICAL_ID, HORIZONTAL_ID, HORIZONTAL_1_ID, HORIZONTAL_2_ID, NEITHER_ID, IGNORED_ID = 1, 2, 3, 4, 5, 6
LINE_CLASSES = {
    VERTICAL_ID: ("vertical (zenith VP)", ZENITH),
    HORIZONTAL_ID: ("horizontal", HORIZONTAL),
    HORIZONTAL_1_ID: ("horizontal, VP 1", HORIZONTAL_1),
    HORIZONTAL_2_ID: ("horizontal, VP 2", HORIZONTAL_2),
    NEITHER_ID: ("neither", NEGATIVE),
    IGNORED_ID: ("ignored (between δ0 and δ1)", IGNORED),
}
_CLASS_RGB = np.zeros((max(LINE_CLASSES) + 1, 3), np.uint8)
for _id, (_name, _rgb) in LINE_CLASSES.items():
    _CLASS_RGB[_id] = _rgb


def line_classes(zenith_labels: np.ndarray, horizontal_labels: np.ndarray, first_inliers=None, second_inliers=None) -> np.ndarray:
    """(N,) labels in {1, 0, -1} -> (N,) uint16 class ids of ``LINE_CLASSES``. Positives win over
    ignored, ignored over negative; a line positive for both classes is vertical; horizontal
    positives among ``first_inliers`` / ``second_inliers`` get the VP 1 / VP 2 class."""
    zenith_labels, horizontal_labels = np.asarray(zenith_labels), np.asarray(horizontal_labels)
    out = np.full(len(zenith_labels), NEITHER_ID, np.uint16)
    out[(zenith_labels == -1) | (horizontal_labels == -1)] = IGNORED_ID
    h_pos = horizontal_labels == 1
    out[h_pos] = HORIZONTAL_ID
    if first_inliers is not None:
        out[h_pos & np.asarray(first_inliers, bool)] = HORIZONTAL_1_ID
    if second_inliers is not None:
        out[h_pos & np.asarray(second_inliers, bool)] = HORIZONTAL_2_ID
    out[zenith_labels == 1] = VERTICAL_ID
    return out


def class_colors(class_ids: np.ndarray) -> np.ndarray:
    """(N,) class ids -> (N, 3) uint8 RGB."""
    return _CLASS_RGB[np.asarray(class_ids, np.intp)]
