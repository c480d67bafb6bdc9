"""Cost of logging one full debug frame to Rerun: time and .rrd growth, against a naive baseline.

    .venv/bin/python bench/bench_rerun_log.py [--frames 10] [--rounds 3]

One frame = the label stepper's nine stages of a 512-segment trace (image JPEG, one batched
LineStrips2D of 512 segments per stage, the candidates) plus the attention inspector's six decoder
layers (8 heads x 3 queries on a 16x16 grid, head means, the attention tensor, top-3 line tokens,
query->line and score colours, per-layer predictions, errors and text), of the embedded demo scene
through the untrained paper network. The inputs (trace, inspection) are computed once, untimed.

``ours``: what the apps do (``ctrlc_viz.rerun_labels`` / ``rerun_attention``: per-layer data in
one ``send_columns`` per entity, segment strips sent once, the apps' batcher, no log_time /
log_tick). ``baseline``: the same content with one ``rr.log`` per item and layer, strips resent
every layer, Rerun's default recording. Each frame is flushed to the file before the size is read; times include the flush.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import rerun as rr
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from _common import machine  # noqa: E402

from ctrlc_core.data import records  # noqa: E402
from ctrlc_core import labels as LB  # noqa: E402
from ctrlc_core import lines as L  # noqa: E402
from ctrlc_core.calibrate import Calibrator  # noqa: E402
from ctrlc_core.model import CTRLC  # noqa: E402
from ctrlc_viz import colors, rerun_attention, rerun_labels, rerun_sinks  # noqa: E402
from ctrlc_viz import rerun_log as RL  # noqa: E402
from ctrlc_viz import rerun_paths as P  # noqa: E402


def prepare():
    frame = records.demo_frame()
    ls = L.extract_lines(frame.image)
    _, mask, index = L.sample_segments(ls.segments, 512, seed=0)
    ls = ls.subset(index[mask])
    rec = frame.record
    trace = LB.trace_labels(ls.lines, ls.lengths, rec.zenith_vp, rec.horizon, seed=0, segments=ls.segments)
    scene = rerun_labels.LabelScene(frame.image, rec.zenith_vp, rec.horizon, frame.K_n, frame.up, frame.focal_px, True,
                                    frame.true_vps, "# bench")
    torch.manual_seed(0)
    ins = Calibrator(CTRLC("paper").eval()).inspect(frame.image)
    return frame, trace, scene, ins


def log_ours(f, frame, trace, scene, ins):
    rerun_labels.log_label_trace(trace, scene, tick=lambda s: 10 * f + s, frame=f)
    # the stepper logged the image; the inspector's layers go over the same image entity
    rerun_attention.log_inspection(ins, None, "# bench", frame.record, tick=lambda layer: 100 * f + layer, frame=f)


def log_stepper_only(f, frame, trace, scene, ins):
    """One frame of the label stepper alone (``apps/label_stepper.py``)."""
    rerun_labels.log_label_trace(trace, scene, tick=lambda s: 10 * f + s, frame=f)


def log_inspector_only(f, frame, trace, scene, ins):
    """One frame of the attention inspector alone (``apps/attention_inspector.py``): it logs the image."""
    rerun_attention.log_inspection(ins, frame.image, "# bench", frame.record, tick=lambda layer: 100 * f + layer, frame=f)


def log_baseline(f, frame, trace, scene, ins):
    """The same content, one rr.log per item and layer."""
    rr.set_time(P.FRAME, sequence=f)
    rerun_labels.log_label_trace(trace, scene, tick=lambda s: 10 * f + s)
    nq = ins.num_queries
    cross = ins.attention["dec_cross"]
    distinct = rerun_attention.distinct_slots(ins)
    segs = ins.prepared.segments_px[ins.slot_segment[distinct]]
    w, h = ins.grid.image_size
    rerun_attention.log_colour_bar(w, h)
    for layer in range(ins.num_layers):
        rr.set_time(P.LAYER, sequence=100 * f + layer)
        for qi, q in enumerate(ins.query_names):
            rr.log(P.attention_path(q), rr.Image(RL.heat_rgba(cross[layer, :, qi].mean(0))))
            for head in range(cross.shape[1]):
                rr.log(P.attention_path(q, head), rr.Image(RL.heat_rgba(cross[layer, head, qi])))
        RL.log_tensor(P.CROSS_TENSOR, cross[layer, :, :nq], ("head", "query", "y", "x"))
        slots = rerun_attention.top_line_slots(ins, layer, 3)
        for r, s in enumerate(slots):
            rr.log(P.line_attention_path(r), rr.Image(RL.heat_rgba(cross[layer, :, nq + s].mean(0))))
        self_att = ins.attention["dec_self"][layer].mean(0)
        for qi, q in enumerate(ins.query_names):
            v = rerun_attention.per_segment(ins, self_att[qi, nq:], distinct)
            RL.log_segments(segs, P.self_attention_path(q), colors_rgb=RL.colormap_rgb(v, 0, v.max()), outline=False)
        for kind, key in (("vertical", "vline"), ("horizontal", "hline")):
            RL.log_segments(segs, P.score_path(kind), colors_rgb=RL.colormap_rgb(ins.layers[key][layer, distinct]), outline=False)
        RL.log_outline(segs, P.TOKEN_OUTLINE, rerun_attention.TOKEN_RADIUS)  # the views' shared rim
        cal = ins.layer_calibrations[layer]
        RL.log_horizon(P.horizon_path("pred"), cal.horizon, w, h, color=colors.LAYER_PREDICTION)
        for name, value in rerun_attention.image_errors(cal, frame.record).items():
            RL.log_scalar(name, value)
        RL.log_text(f"layer {layer}")


def run(name, log_frame, ours: bool, data, frames: int, folder: Path):
    """-> (median wall s, median process CPU s (Rerun's encoder threads included), median bytes)
    per frame. ``ours``: the apps' recording (their batcher, only their timelines); else Rerun's
    default recording."""
    path = folder / f"{name}.rrd"
    batcher = rerun_sinks.BATCHER if ours else rr.ChunkBatcherConfig.DEFAULT()
    rec = rr.RecordingStream(f"bench_{name}", make_default=True, make_thread_default=True, batcher_config=batcher)
    if ours:  # as rerun_sinks.new_recording: only the apps' timelines
        rec.set_log_time_enabled(False)
        rec.set_log_tick_enabled(False)
    rec.save(str(path))
    rec.flush()
    times, cpus, sizes = [], [], []
    for f in range(frames + 1):  # frame 0 warms up (imports, caches) and is not counted
        size0 = os.path.getsize(path)
        c, t = time.process_time(), time.perf_counter()
        log_frame(f, *data)
        rec.flush()
        dt, dc = time.perf_counter() - t, time.process_time() - c
        if f:
            times.append(dt)
            cpus.append(dc)
            sizes.append(os.path.getsize(path) - size0)
    rr.disconnect()
    return statistics.median(times), statistics.median(cpus), statistics.median(sizes)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=10)
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds of every variant")
    args = parser.parse_args()
    rr.set_strict_mode(True)
    print(f"machine: {machine()}")
    data = prepare()
    ins = data[3]
    print(f"frame: {len(data[1].lines)} segments x {rerun_labels.NUM_STAGES} stages, {len(data[1].candidates)} candidates; "
          f"attention {ins.attention['dec_cross'].shape[0]} layers x {ins.attention['dec_cross'].shape[1]} heads x "
          f"{ins.num_queries} queries on {ins.grid.shape[0]}x{ins.grid.shape[1]}")
    variants = (("baseline", log_baseline, False), ("ours", log_ours, True), ("ours, stepper alone", log_stepper_only, True),
                ("ours, inspector alone", log_inspector_only, True))
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):  # interleaved rounds: the host's load moves every variant alike
            for i, (name, fn, ours) in enumerate(variants):
                t, cpu, size = run(f"r{r}_{i}", fn, ours, data, args.frames, Path(tmp))
                print(f"round {r + 1}, {name}: median {t * 1e3:.1f} ms per frame (logging + flush; CPU {cpu * 1e3:.1f} ms), "
                      f".rrd grows {size / 1e6:.3f} MB per frame (median of {args.frames} frames)")
    print(f"load after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
