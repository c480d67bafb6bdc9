"""How the live views of ``ctrlc train`` end: after an error or an interrupted run they close
without holding (the ``--serve`` server stopped, no stray .rrd), after a successful run
``--serve`` holds; the rerun server is never left behind when opening the views fails."""

from __future__ import annotations

import types
from pathlib import Path

import pytest

from apps import cli
from ctrlc_core import train as T
from ctrlc_viz import rerun_sinks
from test_train_views import FAST


class FakeViewer:
    """Stands in for the ``rerun --serve-web`` server; ``alive()`` fails the test when held."""

    url = "http://127.0.0.1:1/"
    grpc_url = "rerun+http://127.0.0.1:1/proxy"
    web_port = grpc_port = 1

    def __init__(self, may_hold: bool):
        self.may_hold, self.closed, self.held = may_hold, 0, 0

    def start(self):
        return self

    def alive(self):
        if not self.may_hold:
            raise AssertionError("the views held the --serve server after an error")
        self.held += 1
        return False  # "the rerun server stopped": the hold ends at once

    def close(self):
        self.closed += 1

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _serve(monkeypatch, viewer):
    def setup(args, application_id, blueprint, default_save, live=False):
        path = Path(args.save or default_save)
        path.parent.mkdir(parents=True, exist_ok=True)
        rerun_sinks.new_recording(application_id).save(str(path))
        return rerun_sinks.Sink("serve", path, viewer=viewer)

    monkeypatch.setattr(rerun_sinks, "setup", setup)


def _run(out, *flags):
    return cli.main(["train", "--out", str(out), "--rerun", *flags, *[f"--set={s}" for s in FAST]])


@pytest.mark.parametrize("error", [T.TrainError("bad run"), T.NonFiniteLossError("nan loss", 3, ["s0"], "last.pth")])
def test_serve_after_an_error_closes_without_holding(tmp_path, monkeypatch, error):
    viewer = FakeViewer(may_hold=False)
    _serve(monkeypatch, viewer)

    def train(cfg, hooks=(), **kw):
        raise error

    monkeypatch.setattr(T, "train", train)
    assert _run(tmp_path / "run", "--serve") in (1, 2)
    assert viewer.closed >= 1


def test_serve_after_an_interrupted_run_closes_without_holding(tmp_path, monkeypatch):
    viewer = FakeViewer(may_hold=False)
    _serve(monkeypatch, viewer)
    result = types.SimpleNamespace(status="interrupted", step=3, checkpoint="last.pth", run_dir=str(tmp_path / "run"))
    monkeypatch.setattr(T, "train", lambda cfg, hooks=(), **kw: result)
    assert _run(tmp_path / "run", "--serve") == 130
    assert viewer.closed >= 1


def test_serve_after_a_successful_run_holds_then_stops_the_server(tmp_path, monkeypatch, capsys):
    viewer = FakeViewer(may_hold=True)
    _serve(monkeypatch, viewer)
    result = types.SimpleNamespace(status="done", step=4, epoch=1, checkpoint="last.pth", run_dir=str(tmp_path / "run"))
    monkeypatch.setattr(T, "train", lambda cfg, hooks=(), **kw: result)
    assert _run(tmp_path / "run", "--serve") == 0
    assert viewer.held >= 1 and viewer.closed >= 1
    assert "the rerun server stopped" in capsys.readouterr().err


def test_a_refused_run_folder_leaves_no_stray_recording(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "last.pth").write_bytes(b"x")
    (out / "live.rrd").write_bytes(b"earlier part")
    assert _run(out) == 2
    assert "already holds a run" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == ["last.pth", "live.rrd"]
    assert (out / "live.rrd").read_bytes() == b"earlier part"


def test_a_failing_viser_view_stops_the_rerun_server(tmp_path, monkeypatch):
    from ctrlc_viz import viser_train

    viewer = FakeViewer(may_hold=False)
    _serve(monkeypatch, viewer)

    def no_viser(*a, **kw):
        raise OSError("port taken")

    monkeypatch.setattr(viser_train, "ViserTrainView", no_viser)
    monkeypatch.setattr(T, "train", lambda *a, **kw: pytest.fail("trained without its views"))
    assert _run(tmp_path / "run", "--serve", "--viser") == 2
    assert viewer.closed >= 1
    assert not any((tmp_path / "run").glob("*.rrd"))


def test_setup_stops_the_server_when_the_recording_fails(tmp_path, monkeypatch):
    viewer = FakeViewer(may_hold=False)
    monkeypatch.setattr(rerun_sinks, "LoopbackViewer", lambda *a, **kw: viewer)
    monkeypatch.setattr(rerun_sinks, "free_port", lambda port=0, host=None: port)

    def broken(application_id):
        raise RuntimeError("no recording")

    monkeypatch.setattr(rerun_sinks, "new_recording", broken)
    args = types.SimpleNamespace(serve=True, save=None, port=0, web_viewer_port=0, stdout=False, connect=False, spawn=False)
    with pytest.raises(RuntimeError):
        rerun_sinks.setup(args, "ctrlc_test", None, tmp_path / "live.rrd", live=True)
    assert viewer.closed == 1


def test_viser_redraws_hold_the_view_lock(monkeypatch):
    """The queue thread and viser's callback threads both redraw: every redraw holds the lock."""
    from ctrlc_viz import viser_train

    view = viser_train.ViserTrainView(port=0)
    owned = []

    class Scene:
        def __init__(self, *a, **kw):
            owned.append(view._lock._is_owned())
            self.nodes = {}

        def update(self, *a):
            owned.append(view._lock._is_owned())

    try:
        monkeypatch.setattr(viser_train, "CameraScene", Scene)
        monkeypatch.setattr(viser_train, "errors_table", lambda samples: "")
        monkeypatch.setattr(view, "_show", lambda k: owned.append(view._lock._is_owned()))
        view._draw(types.SimpleNamespace(samples=[types.SimpleNamespace(calibration=None, camera=None, image=None)] * 2, full=False, step=0, epoch=0))
    finally:
        view.close()
    assert len(owned) == 5 and all(owned)


def test_replay_of_a_corrupt_preview_is_one_line(tmp_path, monkeypatch, capsys):
    import zipfile

    from ctrlc_core.train import previews as preview_store

    def corrupt(run_dir):
        raise zipfile.BadZipFile("File is not a zip file")

    monkeypatch.setattr(preview_store, "replay", corrupt)
    assert cli.main(["train", "--replay", str(tmp_path), "--rerun"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a zip file" in err[0]
