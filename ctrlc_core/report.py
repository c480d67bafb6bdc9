"""The one place results become text: tables of evaluation summaries (``evaluate.summarize``),
the prose summary ``ctrlc evaluate`` prints, and the one-line validation summary of training's
flat metrics (``train.validation.validate_model``) that the engine echoes and model cards show.
Pure: every function returns strings; the callers print them."""

from __future__ import annotations

import numpy as np


def _mm(s: dict, key: str, scale: float = 1.0) -> str:
    v = s[key]
    if not np.isfinite(v["median"]):
        return "–"
    return f"{v['mean'] * scale:.2f} / {v['median'] * scale:.2f}"


def _pct(x: float) -> str:
    return f"{x * 100:.2f}" if np.isfinite(x) else "–"


def _aucs(s: dict, key: str) -> str:
    a = s.get(key) or {}
    return " / ".join(f"{v * 100:.1f}" for v in a.values()) if a else "–"


ACCURACY_HEADER = ("| method | n | up ° mean / median | pitch ° | roll ° | FoV ° | horizon AUC % | "
                   "vertical lines acc % | horizontal lines acc % | refined |\n|---|---|---|---|---|---|---|---|---|---|")
AUC_HEADER = ("| method | up AUC@1/5/10° % | pitch AUC@1/5/10° % | roll AUC@1/5/10° % | FoV AUC@1/5/10° % |\n"
              "|---|---|---|---|---|")


def accuracy_row(label: str, s: dict) -> str:
    """One row of the paper-style accuracy table (``ACCURACY_HEADER``) from a summary."""
    refined = "–" if s.get("refined") is None else f"{s['refined']} of {s['n']}"
    return (f"| {label} | {s['n']} | {_mm(s, 'up_error_deg')} | {_mm(s, 'pitch_error_deg')} | {_mm(s, 'roll_error_deg')} | "
            f"{_mm(s, 'fov_error_deg')} | {_pct(s['horizon_auc'])} | {_pct(s['vline_classification']['accuracy'])} | "
            f"{_pct(s['hline_classification']['accuracy'])} | {refined} |")


def auc_row(label: str, s: dict) -> str:
    """One row of the GeoCalib-style AUC table (``AUC_HEADER``) from a summary."""
    return f"| {label} | {_aucs(s, 'up_auc')} | {_aucs(s, 'pitch_auc')} | {_aucs(s, 'roll_auc')} | {_aucs(s, 'fov_auc')} |"


def format_tables(summaries: dict, layer_summaries: dict | None = None) -> str:
    """Markdown tables for label -> summary: the paper-style accuracy table (up, pitch, roll, FoV
    mean / median in degrees, horizon AUC, line-classification accuracy, images refined), the
    AUC@1/5/10° table and, for label -> [summary per decoder layer], the per-layer table (the
    paper's Table 5: layer 1 is the first decoder layer)."""
    parts = [ACCURACY_HEADER] + [accuracy_row(k, s) for k, s in summaries.items()]
    parts += ["", AUC_HEADER] + [auc_row(k, s) for k, s in summaries.items()]
    for label, layers in (layer_summaries or {}).items():
        parts += ["", f"per decoder layer, {label}:", ACCURACY_HEADER.replace("| method |", "| layer |")]
        parts += [accuracy_row(str(k + 1), s) for k, s in enumerate(layers)]
    return "\n".join(parts)


def format_summary(name: str, s: dict) -> str:
    """One table row: horizon AUC, up / zenith / pitch / roll / FoV mean and median, ms per image."""
    mm = lambda k: f"{s[k]['mean']:.2f} / {s[k]['median']:.2f}"
    return (f"| {name} | {s['n']} | {s['horizon_auc'] * 100:.2f} | {mm('up_error_deg')} | {mm('zenith_error_deg')} | "
            f"{mm('pitch_error_deg')} | {mm('roll_error_deg')} | {mm('fov_error_deg')} | {s['time_s']['median'] * 1000:.1f} |")


TABLE_HEADER = ("| method | n | horizon AUC % | up ° mean / median | zenith ° mean / median | pitch ° | roll ° | FoV ° | ms / image (median) |\n"
                "|---|---|---|---|---|---|---|---|---|")


# ---------------------------------------------------------------------------------------------
# Several methods over one set of records: network alone, + refinement, per layer, classical
# ---------------------------------------------------------------------------------------------


def _mean_median(s: dict, key: str) -> str:
    v = s[key]
    return "n/a" if not np.isfinite(v["median"]) else f"mean {v['mean']:.2f}, median {v['median']:.2f}"


def _interval(lo: float, hi: float) -> str:
    return f" (95% bootstrap over the images: {lo * 100:.1f} to {hi * 100:.1f}%)" if np.isfinite(lo) else ""


def summary_lines(s: dict, method: str, data: str, n_items: int, failed: int) -> list[str]:
    """The prose summary of one method's ``evaluate.summarize`` output: images scored, horizon
    AUC with its bootstrap interval (York Urban: both horizon definitions), each angular error
    with its AUC@1/5/10°, time per image and statuses."""
    out = [f"method: {method}, data: {data}, images: {s['n']} scored, {failed} failed of {n_items}"]
    if np.isfinite(s["horizon_auc"]):
        which = " (a) plane orthogonal to the gt.csv zenith" if "horizon_auc_nonorthogonal" in s else ""
        out.append(f"horizon AUC{which}: {s['horizon_auc'] * 100:.2f}%{_interval(*s['horizon_auc_interval'])}   "
                   f"horizon error (/H): {_mean_median(s, 'horizon_error')}")
    if np.isfinite(s.get("horizon_auc_nonorthogonal", np.nan)):  # York Urban's second ground-truth horizon
        out.append(f"horizon AUC (b) line through the gt_nonorthogonal.csv horizontal VPs: "
                   f"{s['horizon_auc_nonorthogonal'] * 100:.2f}%{_interval(*s['horizon_auc_nonorthogonal_interval'])}   "
                   f"horizon error (/H): {_mean_median(s, 'horizon_error_nonorthogonal')}")
    for key, name in (("up_error_deg", "up"), ("zenith_error_deg", "zenith"), ("pitch_error_deg", "pitch"),
                      ("roll_error_deg", "roll"), ("fov_error_deg", "FoV")):
        if np.isfinite(s[key]["median"]):
            auc = s.get(key.replace("_error_deg", "_auc")) or {}
            auc_txt = ("   AUC@1/5/10: " + " / ".join(f"{v * 100:.1f}" for v in auc.values())) if auc else ""
            out.append(f"{name} error (deg): {_mean_median(s, key)}{auc_txt}")
    out.append(f"time per image: median {s['time_s']['median'] * 1e3:.1f} ms   status: {s['status']}")
    if s.get("confidence"):
        out.append(confidence_line(s["confidence"]))
    return out


def confidence_line(r: dict) -> str:
    """``metrics.confidence_reliability``'s result in one line: the AUROC, then per confidence bin
    with images the share of horizons within the tolerance."""
    last = len(r["bins"]) - 1  # the last bin is closed
    bins = ", ".join(f"[{b['lo']:g}, {b['hi']:g}{']' if k == last else ')'} {b['n']} img {b['good'] * 100:.0f}%"
                     for k, b in enumerate(r["bins"]) if b["n"])
    return (f"confidence: AUROC {_maybe(r['auroc'], '.3f')} for a horizon error <= {r['tolerance']:g} H "
            f"({_maybe(r['good'], '.0f', 100)}% of the images); within it by confidence: {bins}")


def _maybe(v, spec: str, scale: float = 1.0) -> str:
    return "–" if v is None or not np.isfinite(v) else format(v * scale, spec)


def validation_line(m: dict, lines: bool = False) -> str:
    """Training's flat validation metrics in one line: horizon AUC, the median up and FoV errors,
    the loss (when there), the image-only AUC and up error (runs with line dropout), and with
    ``lines`` the two line-classification accuracies."""
    text = (f"horizon AUC {_maybe(m.get('horizon_auc'), '.1f', 100)}%, up {_maybe(m.get('up_error_deg_median'), '.2f')} deg, "
            f"FoV {_maybe(m.get('fov_error_deg_median'), '.2f')} deg (medians)")
    if "loss" in m:
        text += f", loss {_maybe(m['loss'], '.3f')}"
    if lines:
        text += (f", vertical / horizontal line accuracy {_maybe(m.get('vline_accuracy'), '.1f', 100)} / "
                 f"{_maybe(m.get('hline_accuracy'), '.1f', 100)}%")
    if "no_lines_horizon_auc" in m:
        text += (f"; without lines: horizon AUC {_maybe(m['no_lines_horizon_auc'], '.1f', 100)}%, "
                 f"up {_maybe(m.get('no_lines_up_error_deg_median'), '.2f')} deg")
    return text


__all__ = ["ACCURACY_HEADER", "AUC_HEADER", "TABLE_HEADER", "accuracy_row", "auc_row", "format_summary", "format_tables",
           "summary_lines", "validation_line"]
