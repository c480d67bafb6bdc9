"""Camera viewer speed: time from a slider change to the updated scene and 2-D overlay.

    .venv/bin/python bench/bench_camera_viewer.py [--repeats 40]

For each source (a loaded 640x480 image, the synthetic scene re-rendered at 640x480, a panorama
re-cropped at 640x480) one slider at a time (pitch, roll, FoV in turn) is set to a random value
from Python, which runs its callback as a browser's change would; the clock stops when the worker
has redrawn the 3-D pair, the 2-D overlay and the readout (``CameraViewer.wait_frame``). A
websocket client stays connected and reads every message, so viser serializes and sends them as
for a browser. Also timed: how long the slider callback holds the calling (GUI) thread, and, in
the same run as the baseline, the core work alone (``render_scene`` / ``EquirectPanorama.view``
at the same cameras, and the classical estimator for the prediction of a re-rendered view).
Targets: <= 20 ms for a loaded image, <= 60 ms with re-rendering.
"""

from __future__ import annotations

import argparse
import datetime
import sys
import threading
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _common import machine, shared_data_dir  # noqa: E402

from ctrlc_core.calibrate import build_calibrator  # noqa: E402
from ctrlc_core.data import view_sources  # noqa: E402
from ctrlc_core.data.view_sources import FixedImageSource  # noqa: E402
from ctrlc_core.data.demo_scene import load_demo_scene  # noqa: E402
from ctrlc_viz.camera_viewer import CameraViewer  # noqa: E402
from ctrlc_viz.viser_gui import PITCH_RANGE_DEG, ROLL_RANGE_DEG, VFOV_RANGE_DEG  # noqa: E402


class Reader:
    """A websocket client that reads (and drops) everything the server sends."""

    def __init__(self, port: int):
        import viser
        from websockets.sync.client import connect

        self.ws = connect(f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"], max_size=None)
        self.bytes = 0
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        try:
            for message in self.ws:
                self.bytes += len(message)
        except Exception:  # noqa: BLE001 - closed at the end
            pass

    def close(self):
        self.ws.close()


def slider_events(rng, n: int):
    """(slider index, value in degrees): pitch, roll, FoV in turn, uniform over their ranges."""
    ranges = (PITCH_RANGE_DEG, ROLL_RANGE_DEG, VFOV_RANGE_DEG)
    return [(i % 3, float(np.round(rng.uniform(*ranges[i % 3]), 1))) for i in range(n)]


def time_viewer(viewer: CameraViewer, events, frames_per_event: int, bar) -> tuple[np.ndarray, np.ndarray, list]:
    """-> (total seconds per event, seconds the callback held the caller, cameras drawn)."""
    sliders = viewer.sliders.sliders[:3]
    totals, callers, cameras = [], [], []
    for index, value in events:
        n = viewer.frames
        t0 = time.perf_counter()
        sliders[index].value = value
        t1 = time.perf_counter()
        if not viewer.wait_frame(n + frames_per_event - 1, timeout=60):
            raise RuntimeError("no redraw within 60 s")
        totals.append(time.perf_counter() - t0)
        callers.append(t1 - t0)
        cameras.append(viewer.sliders.values())
        bar.update()
    return np.array(totals), np.array(callers), cameras


def ms(x) -> str:
    return f"{np.median(x) * 1e3:.1f} ms (p90 {np.percentile(x, 90) * 1e3:.1f})"


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=40, help="slider changes per source")
    p.add_argument("--warmup", type=int, default=3)
    args = p.parse_args()

    calibrator, _ = build_calibrator()
    data = shared_data_dir()
    yud = data / "yud_train" / "gt.csv"
    if yud.exists():
        loaded = view_sources.york_urban_source(yud, 0)
    else:
        demo = load_demo_scene()
        loaded = FixedImageSource("demo scene", demo.image, 640, 480, demo.camera)
    panos = sorted((data / "panoramas").glob("*.jpg"))
    cases = [("loaded image", loaded, False), ("synthetic re-render", view_sources.SyntheticSource(0), False),
             ("synthetic re-render + prediction", view_sources.SyntheticSource(0), True)]
    if panos:
        cases.append(("panorama re-crop", view_sources.panorama_source(panos[0]), False))
    rng = np.random.default_rng(0)
    events = slider_events(rng, args.repeats)
    rows = []
    bar = tqdm(total=len(cases) * (args.repeats + args.warmup), desc="slider changes", unit="change")
    for name, source, with_prediction in cases:
        viewer = CameraViewer(source, calibrator, port=0)
        reader = Reader(viewer.port)
        try:
            viewer.sliders.auto_calibrate.value = with_prediction
            viewer.wait_idle()
            frames = 2 if (with_prediction and source.regenerates) else 1
            time_viewer(viewer, slider_events(np.random.default_rng(1), args.warmup), frames, bar)
            totals, callers, cameras = time_viewer(viewer, events, frames, bar)
            viewer.wait_idle()
        finally:
            reader.close()
            viewer.stop()
        # the baseline, in the same run: the core work alone at the same cameras
        core = []
        for pitch, roll, vfov, yaw in cameras:
            t0 = time.perf_counter()
            view = source.view(pitch, roll, vfov, yaw)
            if with_prediction:
                calibrator.calibrate(view.image)
            core.append(time.perf_counter() - t0)
        rows.append((name, f"{source.name}, {source.width}x{source.height}" if not source.regenerates else source.name,
                     ms(totals), ms(core) if source.regenerates else "—", f"{np.median(callers) * 1e3:.2f} ms",
                     f"{reader.bytes / len(events) / 1024:.0f} KiB"))
    bar.close()

    print(f"\n{datetime.datetime.now():%Y-%m-%d %H:%M}, {machine()}")
    print(f"`{' '.join(['.venv/bin/python', 'bench/bench_camera_viewer.py'] + sys.argv[1:])}`, {args.repeats} slider changes per source\n")
    print("| source | what | slider change -> scene + 2-D overlay drawn | core work alone (baseline) | callback on the GUI thread | sent per change |")
    print("| --- | --- | --- | --- | --- | --- |")
    for row in rows:
        print("| " + " | ".join(row) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
