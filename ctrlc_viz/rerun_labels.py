"""The label stepper's Rerun logging: one :class:`~ctrlc_core.labels.PseudoVPTrace` as nine
stages on the ``stage`` timeline (paper §3.3, Fig. 3), with a markdown text per stage.

1. the LSD segments; 2. their line equations across the image; 3. all pairwise candidates;
4. the candidates near the horizon (rejected ones grey); 5. each candidate's support m_i (marker
size and colour); 6. the first VP and its inliers; 7. the lines removed (and the candidates
built from them, excluded); 8. the second VP and its inliers; 9. the final labels (classes of the
AnnotationContext, the ignore band in its own colour).

Segments are ONE batched LineStrips2D (``image/segments``) logged again, re-coloured, at every
stage. VPs and
candidates far outside the image are clamped into the fixed view bounds, labelled with their
true coordinates, and also shown on the Gaussian sphere (``sphere/...``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import rerun as rr

from ctrlc_core import camera
from ctrlc_core import labels as LB
from ctrlc_core.metrics import matched_direction_errors_deg

from . import colors
from . import rerun_log as RL
from . import rerun_paths as P

STAGE_TITLES = LB.TRACE_STAGES  # numbered 1..9 on the stage timeline, in the text panel and on the console
NUM_STAGES = len(STAGE_TITLES)
NEUTRAL = (225, 225, 225)
DIM = (110, 110, 110)  # segments behind the candidates, and lines not (yet) assigned
CANDIDATE = (255, 210, 80)
CANDIDATE_RADIUS = 2.5
_MAX_CANDIDATE_RADIUS = 9.0


@dataclass
class LabelScene:
    """What the stepper draws a trace against: the image; ``zenith_vp`` / ``horizon`` what the
    labels were built from; ``K_n`` (3, 3)
    normalized intrinsics (sphere directions); ``up`` (3,) camera-frame up; ``is_truth``: GT or
    an estimate (marked NOT ground truth); ``true_vps`` (k, 3) true horizontal VPs or None;
    ``header``: markdown lines that start every stage's text (source, truth)."""

    image: np.ndarray
    zenith_vp: np.ndarray
    horizon: np.ndarray
    K_n: np.ndarray
    up: np.ndarray
    focal_px: float
    is_truth: bool
    true_vps: np.ndarray | None = None
    header: str = ""
    lsd_count: int | None = None

    @property
    def width(self) -> int:
        return int(self.image.shape[1])

    @property
    def height(self) -> int:
        return int(self.image.shape[0])

    @property
    def reference(self) -> str:
        """Entity name of the horizon / zenith: ``gt`` or ``estimate``."""
        return "gt" if self.is_truth else "estimate"


def segments_px(trace: LB.PseudoVPTrace, width: int, height: int) -> np.ndarray:
    """(N, 4) the trace's segments in pixels (``trace_labels(..., segments=...)`` keeps them)."""
    if trace.segments is None:
        raise ValueError("the trace has no segments: pass segments= to trace_labels")
    return camera.normalized_to_pixels(trace.segments.reshape(-1, 2, 2), width, height).reshape(-1, 4)


def true_vp_names(n: int) -> list[str]:
    """``true VP A``, ``true VP B``...: letters, since the pseudo VP1 need not be the first true VP."""
    return [f"true VP {chr(65 + i)}" for i in range(n)]


def vp_errors_deg(trace: LB.PseudoVPTrace, scene: LabelScene) -> np.ndarray:
    """(M,) angle of each pseudo VP (trace order) to its matched true VP, NaN without truth."""
    vps = trace.horizontal_vps
    if scene.true_vps is None or len(vps) == 0:
        return np.full(len(vps), np.nan)
    err = matched_direction_errors_deg(camera.vp_directions(vps, scene.K_n), camera.vp_directions(scene.true_vps, scene.K_n))
    return np.concatenate([err, np.full(len(vps) - len(err), np.nan)])


def _deg(sin_value: float) -> float:
    return float(np.degrees(np.arcsin(sin_value)))


def _segment_colors(n: int, base=NEUTRAL) -> np.ndarray:
    return np.tile(np.asarray(base, np.uint8), (n, 1))


class _Stepper:
    def __init__(self, trace: LB.PseudoVPTrace, scene: LabelScene, tick: Callable[[int], int], frame: int | None):
        self.t, self.s, self.tick, self.frame = trace, scene, tick, frame
        self.bounds = RL.view_bounds(scene.width, scene.height)
        self.cand_ok = trace.candidate_valid
        self.n = len(trace.lines)
        self.segments_px = segments_px(trace, scene.width, scene.height)
        self.texts, self.seg_colors, self.seg_classes, self.cand_style = {}, {}, {}, {}

    # -- pieces ---------------------------------------------------------------------------------

    def text(self, stage: int, lines: list[str]) -> None:
        body = "\n".join(f"- {x}" for x in lines)
        where = "" if self.frame is None else f" (image {self.frame}: timeline {P.STAGE} #{self.tick(stage)})"
        self.texts[stage] = f"{self.s.header}\n\n## Stage {stage}/{NUM_STAGES}: {STAGE_TITLES[stage - 1]}{where}\n\n{body}\n"

    def segments(self, stage: int, colors_rgb: np.ndarray, class_ids: np.ndarray | None = None) -> None:
        self.seg_colors[stage] = colors_rgb
        if class_ids is not None:
            self.seg_classes[stage] = class_ids

    def candidates(self, stage: int, colors_rgb, radii, sphere_radii=0.012) -> None:
        """This stage's look of the valid candidates (colours, marker sizes); their positions go
        out once, at the first stage that shows them, and every stage's look in one send."""
        t, s, k = self.t, self.s, int(self.cand_ok.sum())

        def per_candidate(v, shape):
            v = np.asarray(v)
            return np.broadcast_to(v[self.cand_ok] if v.ndim and len(v) == len(t.candidates) else v, shape)

        if not self.cand_style:
            RL.log_far_points(P.CANDIDATES, t.candidates[self.cand_ok], s.width, s.height, self.bounds, radii=None)
            RL.log_sphere_points(P.SPHERE_CANDIDATES, t.candidates[self.cand_ok], s.K_n, radii=None)
        self.cand_style[stage] = (per_candidate(colors_rgb, (k, 3)).astype(np.uint8), per_candidate(radii, (k,)).astype(np.float32),
                                  per_candidate(sphere_radii, (k,)).astype(np.float32))

    def send_candidate_styles(self) -> None:
        if not self.cand_style:
            return
        stages = sorted(self.cand_style)
        ticks = RL.Ticks(P.STAGE, tuple(self.tick(st) for st in stages), self.frame)
        cols = [self.cand_style[st][0] for st in stages]
        RL.send_points_style(P.CANDIDATES, cols, [self.cand_style[st][1] for st in stages], ticks, rr.Points2D)
        RL.send_points_style(P.SPHERE_CANDIDATES, cols, [self.cand_style[st][2] for st in stages], ticks, rr.Points3D)

    def vp(self, index: int, path: str, sphere_path: str, color, name: str) -> None:
        t, s = self.t, self.s
        v = t.candidates[index]
        RL.log_far_points(path, v, s.width, s.height, self.bounds, colors_rgb=[color], radii=8.0, names=[name], show_labels=True)
        RL.log_sphere_points(sphere_path, v, s.K_n, colors_rgb=[color], radii=0.045, labels=[name])

    def support_style(self, support: np.ndarray, usable: np.ndarray):
        top = float(support[usable].max()) if usable.any() else 0.0
        u = support / top if top > 0 else np.zeros_like(support)
        cols = np.where(usable[:, None], RL.colormap_rgb(u), colors.REJECTED).astype(np.uint8)
        radii = np.where(usable, 1.5 + u * (_MAX_CANDIDATE_RADIUS - 1.5), 1.2)
        return cols, radii, 0.008 + 0.03 * u

    # -- the stages -------------------------------------------------------------------------------

    def stage_1(self):
        t, s = self.t, self.s
        RL.log_image(s.image)
        RL.log_horizon(P.horizon_path(s.reference), s.horizon, s.width, s.height,
                       label="GT horizon" if s.is_truth else "estimated horizon (NOT ground truth)")
        RL.log_far_points(P.zenith_path(s.reference), s.zenith_vp, s.width, s.height, self.bounds,
                          colors_rgb=[colors.ZENITH_DIRECTION], radii=7.0,
                          names=["zenith VP" if s.is_truth else "zenith VP (estimate)"], show_labels=True)
        RL.log_sphere_frame(s.width, s.height, s.focal_px)
        RL.log_sphere_horizon(s.up)
        RL.log_sphere_points(P.SPHERE_ZENITH, s.zenith_vp, s.K_n, colors_rgb=[colors.ZENITH_DIRECTION], radii=0.04, labels=["zenith"])
        if self.frame:  # what the previous frame left
            for path in (P.LINES, P.CANDIDATES, P.VP1, P.VP2, P.TRUE_VPS, P.SPHERE_CANDIDATES, P.SPHERE_VPS, P.SPHERE_TRUE_VPS):
                RL.clear(path)
        RL.log_segments(self.segments_px)  # the strips once; every stage sends its colours (send_segments_style)
        self.segments(1, _segment_colors(self.n))
        lsd = f"LSD found {s.lsd_count} segments; " if s.lsd_count is not None else ""
        zenith = RL.far_point_positions(s.zenith_vp, s.width, s.height, self.bounds,
                                        ["zenith VP" if s.is_truth else "zenith VP (estimate)"])
        self.text(1, [f"{lsd}**{self.n}** segments go into the trace ({int(t.valid.sum())} valid lines)", *zenith,
                      f"horizon and zenith VP: {'ground truth' if s.is_truth else '**an estimate, NOT ground truth**'}"])

    def stage_2(self):
        t, s = self.t, self.s
        self.segments(2, _segment_colors(self.n))
        drawn = RL.log_line_chords(np.where(t.valid[:, None], t.lines, np.nan), s.width, s.height, colors_rgb=[(140, 200, 255, 90)])
        self.text(2, [f"every segment's line l = p0 × p1 (unit, normalized coordinates), drawn across the image: {drawn} lines",
                      "candidates are where two of these lines meet"])

    def stage_3(self):
        t = self.t
        RL.clear(P.LINES)
        self.segments(3, _segment_colors(self.n, DIM))
        self.candidates(3, CANDIDATE, CANDIDATE_RADIUS)
        k = len(t.candidates)
        self.text(3, [f"{k} random pairs of distinct valid lines (num_pairs = {t.params['num_pairs']})",
                      f"{int(self.cand_ok.sum())} intersections ({int((t.candidate_at_infinity & self.cand_ok).sum())} at infinity); "
                      f"{k - int(self.cand_ok.sum())} pairs are the same line",
                      "points far outside the image sit on the view's border, towards where they lie"])

    def stage_4(self):
        t = self.t
        self.segments(4, _segment_colors(self.n, DIM))
        cols = np.where(t.near_horizon[:, None], np.asarray(CANDIDATE, np.uint8), np.asarray(colors.REJECTED, np.uint8))
        self.candidates(4, cols, np.where(t.near_horizon, 3.5, 1.5))
        test = "angle to the horizon plane (focal given)" if t.params["focal_n"] is not None else "d(h, v) = |vᵀh| / (‖v‖‖h‖)"
        self.text(4, [f"kept: **{int(t.near_horizon.sum())}** candidates with {test} ≤ sin {_deg(t.params['horizon_threshold']):.1f}°",
                      f"rejected (grey): {int((self.cand_ok & ~t.near_horizon).sum())}"])

    def stage_5(self):
        t = self.t
        self.segments(5, _segment_colors(self.n, DIM))
        cols, radii, srad = self.support_style(t.support, t.near_horizon)
        self.candidates(5, cols, radii, srad)
        order = t.near_index[np.argsort(-t.support[t.near_index], kind="stable")][:5]
        best = "; ".join(f"#{i}: m = {t.support[i]:.3f} ({t.inlier_count[i]} lines)" for i in order) or "none"
        self.text(5, [f"m_i = summed length of the lines with d(l, v_i) ≤ sin {_deg(t.params['inlier_threshold']):.1f}° (colour and size)",
                      f"largest: {best}"])

    def stage_6(self):
        t, s = self.t, self.s
        cols = _segment_colors(self.n, DIM)
        cols[t.first_inliers] = colors.HORIZONTAL_1
        self.segments(6, cols)
        self.candidates(6, colors.REJECTED, 1.2, 0.006)
        if s.true_vps is not None:
            RL.log_far_points(P.TRUE_VPS, s.true_vps, s.width, s.height, self.bounds, colors_rgb=[colors.GT_MARKER], radii=6.0,
                              names=true_vp_names(len(s.true_vps)), show_labels=True, label_below=True)
            # unlabelled on the sphere (a pseudo VP sits on its true VP there: the labels would cover
            # each other); the text panel names them
            RL.log_sphere_points(P.SPHERE_TRUE_VPS, s.true_vps, s.K_n, colors_rgb=[colors.GT_MARKER], radii=0.035)
        if t.first_index >= 0:
            self.vp(t.first_index, P.VP1, f"{P.SPHERE_VPS}/vp1", colors.HORIZONTAL_1, "VP1")
            line = f"candidate #{t.first_index}: m = {t.support[t.first_index]:.3f}, **{int(t.first_inliers.sum())}** inlier lines (orange)"
            where = RL.far_point_positions(t.candidates[t.first_index], s.width, s.height, self.bounds, ["VP1"])
        else:
            line, where = "no candidate near the horizon has support: no VP", []
        truths = ([] if s.true_vps is None else ["white markers: the true VPs (on the sphere unlabelled, under the pseudo VPs)"] +
                  RL.far_point_positions(s.true_vps, s.width, s.height, self.bounds, true_vp_names(len(s.true_vps))))
        self.text(6, [line, *where, *truths] + ([f"angle to the nearest true VP: {vp_errors_deg(t, s)[0]:.2f}°"] if s.true_vps is not None and t.first_index >= 0 else []))

    def stage_7(self):
        t, s = self.t, self.s
        cols = _segment_colors(self.n)
        cols[t.removed] = colors.REJECTED
        self.segments(7, cols)
        if t.first_index >= 0:
            usable = t.near_horizon & ~t.second_excluded
            ccols, radii, srad = self.support_style(t.second_support, usable)
            self.candidates(7, ccols, radii, srad)
        excluded = int((t.near_horizon & t.second_excluded).sum())
        self.text(7, [f"the first VP's **{int(t.removed.sum())}** inliers are taken out (grey)",
                      f"{excluded} near-horizon candidates were built from a removed line: excluded (grey)",
                      "the others' support is recomputed over the remaining lines (colour and size)"])

    def stage_8(self):
        t, s = self.t, self.s
        cols = _segment_colors(self.n, DIM)
        cols[t.removed] = colors.HORIZONTAL_1
        cols[t.second_inliers] = colors.HORIZONTAL_2
        self.segments(8, cols)
        if t.second_index >= 0:
            self.vp(t.second_index, P.VP2, f"{P.SPHERE_VPS}/vp2", colors.HORIZONTAL_2, "VP2")
            line = (f"candidate #{t.second_index}: m = {t.second_support[t.second_index]:.3f}, "
                    f"**{int(t.second_inliers.sum())}** inlier lines (green)")
            where = RL.far_point_positions(t.candidates[t.second_index], s.width, s.height, self.bounds, ["VP2"])
        else:
            line, where = "no second VP: " + ("; ".join(t.messages) or "no candidate keeps support"), []
        err = vp_errors_deg(t, s)
        extra = [f"angle to the nearest true VP: {err[1]:.2f}°"] if t.second_index >= 0 and len(err) > 1 and np.isfinite(err[1]) else []
        self.text(8, [line, *where] + extra)

    def stage_9(self):
        t, s = self.t, self.s
        RL.clear(P.CANDIDATES)
        RL.clear(P.SPHERE_CANDIDATES)
        classes = colors.line_classes(t.zenith_labels, t.horizontal_labels, t.first_inliers, t.second_inliers)
        self.segments(9, colors.class_colors(classes), classes)
        c = t.label_counts()
        pos, neg = _deg(t.params["positive"]), _deg(t.params["negative"])
        self.text(9, [
            f"vertical c^z: {c['zenith']['positive']} positive, {c['zenith']['negative']} negative, {c['zenith']['ignored']} ignored",
            f"horizontal c^h: {c['horizontal']['positive']} positive, {c['horizontal']['negative']} negative, {c['horizontal']['ignored']} ignored",
            f"positive: d ≤ sin {pos:.0f}°; negative: d ≥ sin {neg:.0f}°; in between: the ignore band (magenta)",
            f"status: **{t.status}**" + (f" ({'; '.join(t.messages)})" if t.messages else ""),
        ])

    def run(self, last: int = NUM_STAGES) -> None:
        for stage in range(1, last + 1):
            rr.set_time(P.STAGE, sequence=self.tick(stage))
            getattr(self, f"stage_{stage}")()
        stages = range(1, last + 1)
        ticks = RL.Ticks(P.STAGE, tuple(self.tick(st) for st in stages), self.frame)
        RL.send_texts([self.texts[st] for st in stages], ticks)
        # every stage's colours; class ids at the stages that have them (empty elsewhere, so a
        # later frame's stages do not inherit them)
        classes = [self.seg_classes.get(st, np.zeros(0, np.uint16)) for st in stages]
        RL.send_segments_style(P.SEGMENTS, [self.seg_colors[st] for st in stages], classes, ticks)
        self.send_candidate_styles()


def log_label_trace(trace: LB.PseudoVPTrace, scene: LabelScene, tick: Callable[[int], int] = lambda s: s,
                    frame: int | None = None, last_stage: int = NUM_STAGES) -> None:
    """Log the stages 1..``last_stage`` (default all nine) of ``trace``: stage s goes to
    ``stage = tick(s)`` and, when given, ``frame``. The segments' strips go out once; each
    stage's colours (and the final class ids) and texts in one ``send_columns`` each."""
    if not 1 <= last_stage <= NUM_STAGES:
        raise ValueError(f"last_stage must be in 1..{NUM_STAGES}, got {last_stage}")
    if frame is not None:
        rr.set_time(P.FRAME, sequence=frame)
    _Stepper(trace, scene, tick, frame).run(last_stage)


def log_vp_errors(trace: LB.PseudoVPTrace, scene: LabelScene) -> np.ndarray:
    """Scalars ``metrics/vp1_error_deg`` and ``metrics/vp2_error_deg`` (pseudo vs true VP, at the
    current time) when the truth is known. Returns the errors."""
    err = vp_errors_deg(trace, scene)
    for i, e in enumerate(err[:2]):
        RL.log_scalar(f"vp{i + 1}_error_deg", e)
    return err
