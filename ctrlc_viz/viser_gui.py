"""viser GUI panels of the camera viewer, one small class per concern: the image source, the
camera sliders, the legend, the numeric readout and the 2-D image. Each builds its widgets in
the current GUI container and exposes plain methods; none holds geometry of its own (the readout
formats ``CameraGeometry`` values, the image panel shows ``camera_overlay.camera_pair_overlay``).
"""

from __future__ import annotations

import html
import re
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from ctrlc_core import camera

from . import colors

SOURCE_KINDS = ("synthetic", "image file", "York Urban", "panorama")
PITCH_RANGE_DEG = (-60.0, 60.0)
ROLL_RANGE_DEG = (-45.0, 45.0)
VFOV_RANGE_DEG = (20.0, 120.0)
YAW_RANGE_DEG = (-180.0, 180.0)
SLIDER_STEP_DEG = 0.1


@dataclass(frozen=True)
class SourceRequest:
    """What the source panel asks for: ``kind`` in ``SOURCE_KINDS``; ``seed`` (synthetic),
    ``path`` (image file, York Urban gt.csv, panorama) and ``index`` (York Urban record)."""

    kind: str = "synthetic"
    seed: int = 0
    path: str = ""
    index: int = 0


class SourcePanel:
    """Pick the image source and load it; ``on_load(SourceRequest)`` runs on "Load"."""

    def __init__(self, gui, initial: SourceRequest, on_load: Callable[[SourceRequest], None], status=None):
        """``status``: a markdown handle for what is loaded (default: one at the end of the panel)."""
        self.kind = gui.add_dropdown("Source", SOURCE_KINDS, initial_value=initial.kind)
        self.seed = gui.add_number("Seed", int(initial.seed), min=0, step=1, hint="synthetic scene: the city and its camera")
        self.path = gui.add_text("Path", initial.path, hint="image file, York Urban gt.csv or equirectangular panorama")
        self.index = gui.add_number("Record", int(initial.index), min=0, step=1, hint="York Urban: 0-based record in gt.csv")
        self.load = gui.add_button("Load")
        self.status = status if status is not None else gui.add_markdown("")
        self.kind.on_update(lambda _: self._show_fields())
        self.load.on_click(lambda _: on_load(self.request()))
        self._show_fields()

    def request(self) -> SourceRequest:
        return SourceRequest(self.kind.value, int(self.seed.value), str(self.path.value).strip(), int(self.index.value))

    def show(self, request: SourceRequest) -> None:
        """Show the fields of a source loaded from elsewhere (the command line)."""
        self.kind.value, self.seed.value, self.path.value, self.index.value = request.kind, request.seed, request.path, request.index
        self._show_fields()

    def set_status(self, text: str) -> None:
        self.status.content = text

    def _show_fields(self) -> None:
        kind = self.kind.value
        self.seed.visible = kind == "synthetic"
        self.path.visible = kind != "synthetic"
        self.index.visible = kind == "York Urban"


SNAP_OPTIONS = ("prediction", "GT")
_MARKDOWN_SPECIAL = re.compile(r"([\\`*_\[\]#<>])")
_BREAK_AFTER = re.compile(r"([_\-./:])")


def wrappable(name: str) -> str:
    """``name`` as markdown text that wraps inside the panel: markdown characters escaped, and a
    zero-width space after each ``_ - . / :`` (a file name has no spaces to break at)."""
    return _BREAK_AFTER.sub("\\1\u200b", _MARKDOWN_SPECIAL.sub(r"\\\1", name))


class CameraSliders:
    """Pitch, roll, vertical FoV and yaw sliders (degrees) and the two snap buttons.

    ``on_change()`` runs after a user moves a slider, and once after :meth:`set` (not once per
    slider). What the sliders mean depends on the source (:meth:`set_mode`)."""

    def __init__(self, gui, on_change: Callable[[], None], on_snap_prediction: Callable[[], None],
                 on_snap_gt: Callable[[], None]):
        self._on_change = on_change
        self._quiet = 0
        self._quiet_lock = threading.Lock()
        self.mode = gui.add_markdown("")
        self.pitch = gui.add_slider("Pitch (°)", *PITCH_RANGE_DEG, SLIDER_STEP_DEG, 0.0, hint="positive: looking up")
        self.roll = gui.add_slider("Roll (°)", *ROLL_RANGE_DEG, SLIDER_STEP_DEG, 0.0,
                                   hint="positive: the horizon's right end rises")
        self.vfov = gui.add_slider("Vertical FoV (°)", *VFOV_RANGE_DEG, SLIDER_STEP_DEG, 60.0)
        self.yaw = gui.add_slider("Yaw (°)", *YAW_RANGE_DEG, SLIDER_STEP_DEG, 0.0,
                                  hint="turns the view (re-rendered sources only); the 3-D cameras keep facing -z: one image does not fix yaw")
        self.snap = gui.add_button_group("Snap to", SNAP_OPTIONS)  # one row: the panel fits a 1000 px window
        self.auto_calibrate = gui.add_checkbox("Re-estimate", True,
                                               hint="re-rendered sources: run the calibrator on every new view")
        for slider in self.sliders:
            slider.on_update(lambda _: self._changed())
        snaps = dict(zip(SNAP_OPTIONS, (on_snap_prediction, on_snap_gt)))
        self.snap.on_click(lambda event: snaps[event.target.value]())  # each does nothing without its camera

    @property
    def sliders(self) -> tuple:
        return self.pitch, self.roll, self.vfov, self.yaw

    def values(self) -> tuple[float, float, float, float]:
        """(pitch, roll, vfov, yaw) in radians."""
        return tuple(float(np.radians(s.value)) for s in self.sliders)

    def set(self, geo: camera.CameraGeometry, keep_yaw: bool = False) -> bool:
        """Move the sliders to a camera (clamped to their ranges), then run ``on_change`` once.
        Returns False when a value had to be clamped."""
        wanted = [np.degrees(geo.pitch), np.degrees(geo.roll), np.degrees(geo.vfov), np.degrees(geo.yaw)]
        sliders = self.sliders[:3] if keep_yaw else self.sliders
        inside = True
        with self._quiet_lock:
            self._quiet += 1
        try:
            for slider, value in zip(sliders, wanted):
                clamped = float(np.clip(value, slider.min, slider.max))
                inside &= bool(np.isclose(clamped, value))
                slider.value = clamped
        finally:
            with self._quiet_lock:
                self._quiet -= 1
        self._on_change()
        return inside

    def set_mode(self, regenerates: bool, has_gt: bool, has_prediction: bool) -> None:
        if regenerates:
            self.mode.content = "Sliders: **the true camera** (views re-rendered)."  # one line: the panel fits 1000 px
        else:
            self.mode.content = "Sliders: **the prediction** over this image."
        self.yaw.disabled = not regenerates
        self.auto_calibrate.visible = regenerates
        available = tuple(o for o, ok in zip(SNAP_OPTIONS, (has_prediction, has_gt)) if ok)
        self.snap.options = available or SNAP_OPTIONS  # only the cameras there are (none: both, greyed out)
        self.snap.disabled = not available

    def _changed(self) -> None:
        with self._quiet_lock:
            quiet = self._quiet > 0
        if not quiet:
            self._on_change()


def _swatch(rgb) -> str:
    r, g, b = rgb
    return (f'<span style="display:inline-block;width:12px;height:12px;margin-right:6px;'
            f'vertical-align:middle;background:rgb({r},{g},{b})"></span>')


class Legend:
    """What the two colours (and the disc) mean."""

    def __init__(self, gui):
        self.html = gui.add_html("")

    def set(self, gt_label: str, prediction_label: str, notes: Sequence[str] = ()) -> None:
        rows = [(colors.GROUND_TRUTH, gt_label), (colors.PREDICTION, prediction_label),
                (colors.HORIZON_PLANE, "horizon plane at camera height")]
        body = "".join(f"<div style='margin:2px 0'>{_swatch(rgb)}{text}</div>" for rgb, text in rows)
        note = ("<div style='margin-top:4px;opacity:0.75'>each camera: frustum with its image, axes (x right, "
                "y down, z forward), up arrow, zenith ray with a dot on the image plane, horizon on the image "
                "plane; at the GT camera a thin arrow shows the prediction's up</div>")
        extra = "".join(f"<div style='margin-top:4px'>{html.escape(n)}</div>" for n in notes)  # e.g. which calibrator
        self.html.content = f"<div style='font-size:0.85em'>{body}{note}{extra}</div>"


def _fmt_point(p) -> str:
    return "at infinity" if p is None else f"({p[0]:.1f}, {p[1]:.1f})"


def camera_numbers(geo: camera.CameraGeometry | None) -> dict[str, str]:
    """The readout's rows for one camera (all from ``CameraGeometry``), as text."""
    if geo is None:
        return {}
    h = geo.horizon_px
    return {
        "pitch": f"{np.degrees(geo.pitch):+.2f}°",
        "roll": f"{np.degrees(geo.roll):+.2f}°",
        "vertical FoV": f"{np.degrees(geo.vfov):.2f}°",
        "horizontal FoV": f"{np.degrees(geo.hfov):.2f}°",
        "focal": f"{geo.focal_px:.1f} px",
        "zenith VP": _fmt_point(geo.zenith_vp_px),
        "horizon left": _fmt_point(h[0]),
        "horizon right": _fmt_point(h[1]),
    }


ROWS = ("pitch", "roll", "vertical FoV", "horizontal FoV", "focal", "zenith VP", "horizon left", "horizon right")


class Readout:
    """The numbers of both cameras, pixels of the original image (origin top-left)."""

    def __init__(self, gui):
        self.markdown = gui.add_markdown("")

    def set(self, prediction: camera.CameraGeometry | None, gt: camera.CameraGeometry | None, lines: list[str] = (),
            pending: bool = False) -> str:
        p, g = camera_numbers(prediction), camera_numbers(gt)
        pred_missing = "computing…" if pending else "—"
        table = ["| | GT | prediction |", "| --- | --- | --- |"]
        for row in ROWS:
            table.append(f"| {row} | {g.get(row, '—')} | {p.get(row, pred_missing)} |")
        extra = list(lines)
        head = []
        geo = gt or prediction
        if geo is not None:
            head.append(f"image {geo.width}×{geo.height} px")
        if prediction is not None and gt is not None:
            angle = np.degrees(np.arccos(np.clip(float(prediction.up @ gt.up), -1.0, 1.0)))
            head.append(f"up vector error: **{angle:.2f}°**")
        if head:
            extra.insert(0, " · ".join(head))
        text = "\n".join(table) + "\n\n" + "  \n".join(extra)  # line breaks, not paragraphs: the panel fits 1000 px
        self.markdown.content = text
        return text


class ImagePanel:
    """The 2-D image with both cameras' horizon and zenith direction."""

    def __init__(self, gui):
        self.image = gui.add_image(np.zeros((240, 320, 3), np.uint8), label=None, format="jpeg", jpeg_quality=85)

    def set(self, overlay_rgb: np.ndarray) -> None:
        self.image.image = overlay_rgb
