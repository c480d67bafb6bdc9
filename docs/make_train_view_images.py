"""Screenshots of the two live training views DURING a short run, as headless Chromium shows
them (tests/browser.py): docs/images/train_rerun.png and docs/images/train_viser.png.

    RERUN_ANALYTICS=off .venv/bin/python docs/make_train_view_images.py [--only rerun|viser]

Each shot starts a small ``ctrlc_core.train`` run (official-tiny network, 320x240 synthetic
scenes, previews every 4 steps) in a thread with the view attached: the Rerun monitor streams
live to the loopback server (``rerun_sinks.setup(..., live=True)``, as ``--rerun --serve``), the
viser view serves on a free port. The page is shot while the run goes on; then the run is
ended (a hook raises KeyboardInterrupt at the next step) and joined. ``tests/test_train_views_browser.py``
calls the same functions.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO), str(REPO / "tests")]

from browser import non_blank_fraction, open_page, viser_ready  # noqa: E402

from ctrlc_core import train as T  # noqa: E402

OUT = REPO / "docs" / "images"
RUN = ["model=official-tiny", "input_size=96x96", "num_lines=64", "synthetic_size=320x240", "batch_size=2",
       "epoch_size=400", "epochs=1", "val_size=4", "preview_samples=4", "num_workers=0", "threads=1", "log_every=1",
       "checkpoint_every=0", "preview_every=4", "progress=false", "lr=1e-3", "lr_backbone=1e-3"]


class _Stopper:
    """A hook that ends the run at its next step once ``event`` is set."""

    def __init__(self):
        self.event = threading.Event()

    def on_step(self, info):
        if self.event.is_set():
            raise KeyboardInterrupt  # caught below: the run ends, the views stay consistent


@contextlib.contextmanager
def training(out: Path, view, more=()):
    """A run in a thread with ``view`` attached; stopped and joined on exit."""
    stopper, errors = _Stopper(), []

    def run():
        try:
            T.train(T.apply_overrides(T.RECIPES["cpu-small"], RUN + [f"out={out}", *more]), hooks=[view, stopper], echo=None)
        except KeyboardInterrupt:
            pass
        except BaseException as err:  # noqa: BLE001 - reported to the caller
            errors.append(err)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    try:
        yield thread
    finally:
        stopper.event.set()
        thread.join(300)
    if errors:
        raise errors[0]


def _canvas_visible(page) -> bool:
    return page.evaluate("document.getElementById('the_canvas_id')?.classList.contains('visible') === true")


def shoot_rerun(png: Path, settle_s: float = 45.0, viewport=(1600, 1000)):
    """The Rerun monitor, live over --serve, during a run -> the page visit."""
    from ctrlc_viz import blueprints, rerun_sinks
    from ctrlc_viz.rerun_train import RerunTrainView

    p = argparse.ArgumentParser()
    rerun_sinks.add_sink_args(p, grpc_port_flag="--rerun-port")
    with tempfile.TemporaryDirectory() as tmp:
        args = p.parse_args(["--serve", "--rerun-port", "0", "--web-viewer-port", "0"])
        sink = rerun_sinks.setup(args, "ctrlc_train", blueprints.training_blueprint(4), Path(tmp) / "live.rrd", live=True)
        view = RerunTrainView()
        try:
            with training(Path(tmp) / "run", view) as thread:
                while thread.is_alive() and view.queue.handled < 12:  # the start eval, steps, a preview or two
                    time.sleep(0.5)

                def after(page):
                    page.wait_for_timeout(settle_s * 1000)
                    page.screenshot(path=str(png), timeout=180_000)

                visit = open_page(sink.viewer.url, until=_canvas_visible, timeout_s=300, viewport=viewport, inspect=after)
                visit.step_at_shot = view.queue.handled
        finally:
            view.close()
            import rerun as rr

            rr.disconnect()
            sink.viewer.close()
    visit.screenshot = png.read_bytes()
    return visit


_LAYOUT_JS = """() => {
  const box = (el) => { const b = el.getBoundingClientRect(); return {x: b.x, y: b.y, width: b.width, height: b.height}; };
  const area = (b) => b.width * b.height;
  const canvases = [...document.querySelectorAll('canvas')].map(box).sort((a, b) => area(b) - area(a));
  const panels = [...document.querySelectorAll('.mantine-Paper-root')].map(box).sort((a, b) => area(b) - area(a));
  return {canvas: canvases[0] || null, panel: panels[0] || null};
}"""


def shoot_viser(png: Path, settle_s: float = 6.0, viewport=(1500, 950)):
    """The viser view during a run (sample 1 picked) -> the page visit and the view's state.
    ``visit.result`` holds the page boxes (x, y, width, height in CSS pixels) of the 3-D canvas
    and of the GUI panel over it: ``{"canvas": ..., "panel": ...}``."""
    from ctrlc_viz.viser_train import ViserTrainView

    view = ViserTrainView(port=0)
    try:
        with tempfile.TemporaryDirectory() as tmp, training(Path(tmp) / "run", view) as thread:
            while thread.is_alive() and not (view.scenes and view.step >= 4):
                time.sleep(0.5)
            view.select(1)
            ready, clients = viser_ready(view.num_clients, settle_s), []

            def until(page) -> bool:
                clients.append(view.num_clients())  # while the page is open
                return ready(page)

            visit = open_page(view.url, screenshot=png, until=until, timeout_s=180, viewport=viewport,
                              inspect=lambda page: page.evaluate(_LAYOUT_JS))
            visit.clients = clients[-1]
    finally:
        view.close()
    return visit


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", choices=("rerun", "viser"))
    args = ap.parse_args()
    OUT.mkdir(parents=True, exist_ok=True)
    for name, shoot in (("rerun", shoot_rerun), ("viser", shoot_viser)):
        if args.only in (None, name):
            png = OUT / f"train_{name}.png"
            visit = shoot(png)
            print(f"wrote {png}: {non_blank_fraction(visit.screenshot):.2f} non-blank, page errors {visit.page_errors}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
