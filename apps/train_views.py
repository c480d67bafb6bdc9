"""The live views of ``ctrlc train``: ``--rerun`` (the training monitor, with Rerun's sink flags)
and ``--viser`` (the camera pairs), attached to a run or, with ``--replay RUN_DIR``, to a
finished one. Thin: the views are ``ctrlc_viz.rerun_train.RerunTrainView`` and
``ctrlc_viz.viser_train.ViserTrainView``; the replay is ``ctrlc_core.train.previews.replay``.

    ctrlc train ... --rerun                     # saves OUT/live.rrd (prints how to open it)
    ctrlc train ... --rerun --serve             # web viewer on 127.0.0.1, live; kept open after the run (Ctrl-C)
    ctrlc train ... --rerun --connect [--url U] # stream to a running viewer
    ctrlc train ... --viser [--port 8080]       # camera pairs on 127.0.0.1 (--hold keeps it open after the run)
    ctrlc train --replay OUT --rerun|--viser    # a finished run: its log and stored previews

While the views are open, SIGTERM and SIGHUP act as Ctrl-C (``apps.signals``): during training
that is the engine's stop request (finish the step, save, return), then the views close; while
they hold, it ends the hold. Either way the ``--serve`` server is stopped. A missing folder of
``--save`` is created, and said so.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import zipfile
from pathlib import Path

from ctrlc_viz import rerun_sinks

from .signals import stop_signals_as_ctrl_c

APP_ID = "ctrlc_train"
DEFAULT_VISER_PORT = 8080


def add_view_args(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("live views (updated at every evaluation: --preview-every N steps)")
    g.add_argument("--rerun", action="store_true", help="the Rerun training monitor (sink: --save PATH, --serve, --connect; "
                                                        "default: save OUT/live.rrd)")
    g.add_argument("--viser", action="store_true", help="the viser camera pairs of the preview samples")
    g.add_argument("--replay", metavar="RUN_DIR", help="show a finished run (its log.jsonl and previews/) instead of training")
    g.add_argument("--hold", action="store_true", help="keep the views open after the run until Ctrl-C (--serve always does)")
    g.add_argument("--host", default="127.0.0.1", help="--viser: the address to bind (default 127.0.0.1)")
    g.add_argument("--port", dest="viser_port", type=int, default=DEFAULT_VISER_PORT,
                   help=f"--viser: port (default {DEFAULT_VISER_PORT}; the next free one if taken)")
    g.add_argument("--view-queue", type=int, default=16, metavar="N",
                   help="updates a view may fall behind before the oldest is dropped (default 16)")
    rerun_sinks.add_sink_args(parser, grpc_port_flag="--rerun-port")


def wants_views(args) -> bool:
    return bool(args.rerun or args.viser)


class Views:
    """The views of one run: ``hooks`` for ``train``. After a successful run ``finish(hold)``
    drains them, reports drops, then (``hold``, or a live ``--serve``) keeps them open until
    Ctrl-C; after an error or an interrupted run ``close()`` drains and closes them, never holding.
    Either way the ``--serve`` server is stopped."""

    def __init__(self, args, num_samples: int, default_save: Path, out=None, consistency: bool = False):
        self.args, self.out = args, out or sys.stderr
        out = self.out
        self.rerun = self.viser = self.sink = None
        self._created = None  # the .rrd this run created (removed again when nothing reached it)
        self._logged = 0  # updates the rerun view got
        self._signals = stop_signals_as_ctrl_c().install()  # restored when the views end
        try:
            if args.rerun:
                from ctrlc_viz import blueprints
                from ctrlc_viz.rerun_train import RerunTrainView

                path = rerun_sinks.sink_path(args, default_save)
                created = path if path is not None and not path.exists() else None
                terms = blueprints.PAPER_TERMS + (("loss_consistency",) if consistency else ())
                self.sink = rerun_sinks.setup(args, APP_ID, blueprints.training_blueprint(num_samples, terms=terms), default_save, live=True)
                self._created = created
                self.rerun = RerunTrainView(maxsize=args.view_queue)
                where = {"serve": f"serving on 127.0.0.1 only, live: open {self.sink.viewer.url}" if self.sink.viewer else "",
                         "save": f"recording to {self.sink.path}", "connect": f"streaming to {args.url or 'the viewer'}"}
                print(f"rerun view: {where.get(self.sink.kind, self.sink.kind)}", file=out, flush=True)
            if args.viser:
                from ctrlc_viz.viser_train import ViserTrainView

                self.viser = ViserTrainView(host=args.host, port=args.viser_port, maxsize=args.view_queue)
                print(f"viser view: open {self.viser.url}", file=out, flush=True)
        except BaseException:
            self.close(report=False)
            raise

    @property
    def hooks(self) -> list:
        return [v for v in (self.rerun, self.viser) if v is not None]

    def close_rerun(self) -> None:
        if self.rerun is not None:
            rerun, self.rerun = self.rerun, None
            rerun.close()
            self._report("rerun", rerun)
            self._logged += rerun.queue.handled + rerun.dropped

    def _report(self, name: str, view) -> None:
        if view.dropped:
            print(f"{name} view: {view.dropped} updates dropped (the view fell behind)", file=self.out)

    def finish(self, hold: bool) -> int:
        """After a successful run: drain, then hold (``hold``, or ``--serve``) until Ctrl-C."""
        return self._end(hold=hold, serve=True)

    def close(self, report: bool = True) -> int:
        """After an error or an interrupted run: drain and close everything, never hold."""
        return self._end(hold=False, serve=False, report=report)

    def _end(self, hold: bool, serve: bool, report: bool = True) -> int:
        code = 0
        try:
            self.close_rerun()
            if self.viser is not None:
                self.viser.wait_idle(30)
            if self.sink is not None:
                if not serve and self._created is not None and not self._logged:
                    rr_disconnect()  # nothing was logged (e.g. the run folder was refused): no stray .rrd
                    self._created.unlink(missing_ok=True)
                elif self.sink.kind == "serve" and not serve:
                    rr_disconnect()
                    if report:
                        print(f"rerun view: wrote {self.sink.path}", file=self.out, flush=True)
                else:
                    if self.sink.kind == "serve" and self.viser is not None:
                        print(f"viser view: still at {self.viser.url}", file=self.out, flush=True)
                    code = rerun_sinks.finish(self.sink, self.args, out=self.out)  # --serve: until Ctrl-C
                    hold = hold and self.sink.kind != "serve"
            if hold and self.viser is not None:
                print(f"viser view: still at {self.viser.url} (Ctrl-C stops)", file=self.out, flush=True)
                try:
                    while True:
                        time.sleep(0.5)
                except KeyboardInterrupt:
                    pass
        finally:
            sink, self.sink = self.sink, None
            try:
                if sink is not None and sink.viewer is not None:
                    sink.viewer.close()  # never leave the rerun server behind
            finally:
                try:
                    if self.viser is not None:
                        viser, self.viser = self.viser, None
                        viser.close()
                        self._report("viser", viser)
                finally:
                    self._signals.restore()
        return code


def rr_disconnect() -> None:
    import rerun as rr

    rr.disconnect()  # flushes and finishes the file


def open_views(args, cfg) -> Views:
    """The views a training run asked for (OSError, one line, when a sink or port fails)."""
    n = cfg.preview_samples if cfg.val_size > 0 else 0
    return Views(args, n, unused_path(Path(cfg.out) / "live.rrd"), consistency=cfg.loss_consistency > 0)


def unused_path(path: Path) -> Path:
    """``path``, or ``stem-2.rrd``, ``stem-3.rrd``, ... : a resumed run never overwrites the
    recording of its earlier part."""
    k = 2
    while path.exists():
        path = path.with_name(f"{path.stem.rsplit('-', 1)[0]}-{k}{path.suffix}")
        k += 1
    return path


def _uses_consistency(run_dir: Path) -> bool:
    """Whether the run's ``config.json`` weights the consistency loss (its per-layer plot is then shown)."""
    try:
        return float(json.loads((run_dir / "config.json").read_text())["config"].get("loss_consistency") or 0) > 0
    except (OSError, ValueError, KeyError, TypeError):
        return False


def run_replay(args, say) -> int:
    """``--replay RUN_DIR``: feed the run's hook calls (``train.previews.replay``) to the views."""
    from ctrlc_core.train import previews

    if not wants_views(args):
        say("ctrlc train: --replay needs --rerun and/or --viser")
        return 2
    run_dir = Path(args.replay)
    try:
        calls = previews.replay(run_dir)
    except (FileNotFoundError, OSError, ValueError, KeyError, zipfile.BadZipFile) as err:
        say(f"ctrlc train: --replay {run_dir}: {err}")
        return 2
    n = max((len(p.samples) for name, p in calls if name == "on_eval"), default=0)
    try:
        views = Views(args, n, unused_path(run_dir / "replay.rrd"), consistency=_uses_consistency(run_dir))
    except OSError as err:
        say(f"ctrlc train: {err}")
        return 2
    for hook in views.hooks:
        hook.lossless = True
    steps = sum(name == "on_step" for name, _ in calls)
    evals = sum(name == "on_eval" and bool(p.samples) for name, p in calls)
    try:
        for name, payload in calls:
            for hook in views.hooks:
                getattr(hook, name)(payload)
        say(f"ctrlc train: replayed {run_dir}: {steps} logged steps, {evals} evaluations with previews")
    except KeyboardInterrupt:
        views.close()
        from apps.signals import interrupt_exit_code

        return interrupt_exit_code()
    except BaseException:
        views.close()
        raise
    return views.finish(hold=args.viser or args.hold)
