"""Overhead of the live views on ``ctrlc train`` throughput: the same short cpu-small run without
a view, with the Rerun monitor saving an .rrd (``--rerun --save``) and with the viser view (no
browser connected), updates (preview evaluations) every ``--every`` steps, interleaved over
``--rounds`` rounds so that load drift hits all three alike.

    .venv/bin/python bench/bench_train_views.py                     # 100 steps x 3 views x 2 rounds
    .venv/bin/python bench/bench_train_views.py --steps 200 --rounds 3 --data synthetic:1

images/s: (steps between the first and the last "train" row of the run's log) x batch / the
time between them (the log's timestamps): data loading, preview evaluations and the viewer
thread's share of the CPU included; the step-0 validation and start-up excluded. Beside it,
the viewer thread's own CPU time (``LiveQueue.cpu_s``) as a share of the run's wall time: the
view's cost whatever the machine's load does meanwhile.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
import tempfile
from datetime import datetime
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from _common import machine  # noqa: E402
from ctrlc_core import train as T  # noqa: E402

VIEWS = ("none", "rerun --save", "viser")


def open_view(kind: str, tmp: Path):
    if kind == "none":
        return None
    if kind == "viser":
        from ctrlc_viz.viser_train import ViserTrainView

        return ViserTrainView(port=0)
    from ctrlc_viz import blueprints, rerun_sinks
    from ctrlc_viz.rerun_train import RerunTrainView

    p = argparse.ArgumentParser()
    rerun_sinks.add_sink_args(p)
    args = p.parse_args(["--save", str(tmp / "live.rrd")])
    rerun_sinks.setup(args, "ctrlc_bench", blueprints.training_blueprint(8), tmp / "live.rrd")
    return RerunTrainView()


def images_per_s(run: Path, batch: int) -> float:
    rows = [json.loads(x) for x in (run / "log.jsonl").read_text().splitlines()]
    train = [r for r in rows if r["kind"] == "train"]
    first, last = train[0], train[-1]
    return (last["step"] - first["step"]) * batch / (last["time"] - first["time"])


def train_wall(run: Path) -> float:
    rows = [json.loads(x) for x in (run / "log.jsonl").read_text().splitlines()]
    return rows[-1]["time"] - rows[0]["time"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--every", type=int, default=50, help="preview evaluations (view updates) every N steps")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--data", action="append", help="sources (default synthetic:1)")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="ctrlc_bench_views_"))
    base = T.apply_overrides(T.RECIPES["cpu-small"], {
        "data": tuple(args.data or ["synthetic:1"]), "max_steps": args.steps, "preview_every": args.every,
        "val_size": 8, "preview_samples": 8, "checkpoint_every": 0, "progress": False, "log_every": 10})
    base = T.apply_overrides(base, args.set)
    print(f"# {datetime.now().strftime('%Y-%m-%d %H:%M')}  {machine()}")
    print(f"# command: {' '.join(sys.argv)}")
    print(f"# cpu-small: input {base.input_size[0]}x{base.input_size[1]}, batch {base.batch_size}, workers {base.num_workers}, "
          f"threads {base.threads}, data {','.join(base.data)}, {args.steps} steps, view updates every {args.every} steps, "
          f"8 preview samples")
    results = {v: [] for v in VIEWS}
    try:
        for r in range(args.rounds):
            for kind in VIEWS:
                run = tmp / f"{r}_{kind.split()[0]}"
                view = open_view(kind, run)
                try:
                    T.train(T.apply_overrides(base, {"out": str(run)}), hooks=[view] if view else [], echo=None)
                finally:
                    if view is not None:
                        view.close()
                ips = images_per_s(run, base.batch_size)
                results[kind].append(ips)
                extra = (f"  viewer thread {view.queue.cpu_s:.2f} CPU s for {view.queue.handled} updates = "
                         f"{100 * view.queue.cpu_s / train_wall(run):.2f}% of the run's wall time, "
                         f"dropped {view.dropped}") if view else ""
                print(f"round {r}  {kind:13s} {ips:6.2f} images/s{extra}  (load {os.getloadavg()[0]:.2f})", flush=True)
                shutil.rmtree(run / "last.pth", ignore_errors=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    ref = statistics.median(results["none"])
    print("\n| view | images/s (median of rounds) | overhead |\n| --- | --- | --- |")
    for kind in VIEWS:
        m = statistics.median(results[kind])
        print(f"| {kind} | {m:.2f} ({', '.join(f'{x:.2f}' for x in results[kind])}) | {100 * (1 - m / ref):+.1f}% |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
