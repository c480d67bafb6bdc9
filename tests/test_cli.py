"""The `ctrlc` command, run in-process through ``apps.cli.main``."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import torch

from apps import cli
from ctrlc_core.model import checkpoint as CK
from ctrlc_core.data.demo_scene import load_demo_scene
from ctrlc_core.model import CTRLC, get_config

from conftest import bf16_missing_reason

REQUIRED = ("image", "width", "height", "pitch_deg", "roll_deg", "vfov_deg", "focal_px", "horizon_px",
            "zenith_vp_px", "method", "checkpoint")


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    torch.manual_seed(0)
    CK.save_checkpoint(CTRLC(get_config("official-tiny")).eval(), d / "tiny.pt")
    torch.manual_seed(0)
    CK.save_checkpoint(CTRLC(get_config("official-tiny", hidden_dim=32, dim_feedforward=64)).eval(), d / "other.pt")
    rgb = load_demo_scene().image
    imgs = d / "imgs"
    imgs.mkdir()
    cv2.imwrite(str(imgs / "a.jpg"), rgb[:, :, ::-1])
    cv2.imwrite(str(imgs / "b.png"), cv2.resize(rgb, (480, 360))[:, :, ::-1])
    (imgs / "notes.txt").write_text("not an image, and not picked up from the folder")
    bad = d / "bad"
    bad.mkdir()
    data = (imgs / "a.jpg").read_bytes()
    (bad / "truncated.jpg").write_bytes(data[: len(data) // 3])
    (bad / "text.jpg").write_text("hello\n")
    cv2.imwrite(str(bad / "tiny.png"), np.zeros((8, 8, 3), np.uint8))
    return d


def _records(path):
    lines = path.read_text().splitlines()
    return [json.loads(s) for s in lines]


def test_cli_writes_jsonl_with_required_fields(files, tmp_path, capsys):
    out = tmp_path / "out.jsonl"
    rc = cli.main(["calibrate", str(files / "imgs"), "--method", "network", "--checkpoint", str(files / "tiny.pt"), "--json", str(out),
                   "--no-progress"])
    assert rc == 0
    recs = _records(out)
    assert [r["image"].rsplit("/", 1)[-1] for r in recs] == ["a.jpg", "b.png"]  # folder: images only, sorted
    for r in recs:
        for k in REQUIRED:
            assert k in r, k
        assert r["method"] == "network" and r["checkpoint"] == str(files / "tiny.pt")
        assert len(r["horizon_px"]) == 2 and r["horizon_px"][1][0] == r["width"]
    assert (recs[1]["width"], recs[1]["height"]) == (480, 360)
    err = capsys.readouterr().err
    assert "no trained weights" not in err


def test_cli_json_to_stdout_glob_and_lines(files, capsys):
    rc = cli.main(["calibrate", str(files / "imgs" / "*.jpg"), "--method", "network", "--checkpoint", str(files / "tiny.pt"), "--json", "-",
                   "--lines", "--precision", "bf16"])
    assert rc == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 1
    rec = json.loads(lines[0])
    ran = "fp32" if bf16_missing_reason() else "bf16"  # the precision that ran is what the JSON says
    assert rec["precision"] == ran and len(rec["segments_px"]) == rec["num_lines"] == len(rec["vline_scores"])


@pytest.mark.parametrize("batch", [1, 3])
def test_cli_bad_inputs_continue_and_exit_2(files, tmp_path, capsys, batch):
    out = tmp_path / "out.jsonl"
    good = str(files / "imgs" / "a.jpg")
    bad = ["missing.jpg", str(files / "bad" / "truncated.jpg"), str(files / "bad" / "text.jpg"), str(files / "bad" / "tiny.png")]
    rc = cli.main(["calibrate", bad[0], bad[1], good, bad[2], bad[3], "--method", "network", "--checkpoint", str(files / "tiny.pt"),
                   "--json", str(out), "--no-progress", "--batch-size", str(batch)])
    assert rc == 2
    err = [s for s in capsys.readouterr().err.splitlines() if s.strip()]
    for name in bad:  # exactly one line per bad image
        assert sum(name in s for s in err) == 1, (name, err)
    assert any("1 image(s) calibrated, 4 failed" in s for s in err)
    recs = _records(out)
    assert len(recs) == 5
    names = [r["image"].rsplit("/", 1)[-1] for r in recs]
    assert names == ["missing.jpg", "truncated.jpg", "a.jpg", "text.jpg", "tiny.png"]  # input order, any batch size
    ok = [r for r in recs if "error" not in r]
    assert len(ok) == 1 and ok[0]["image"] == good  # the batch went on past the bad images
    for r in recs:
        if "error" in r:
            assert "\n" not in r["error"]


def test_cli_wrong_architecture_checkpoint(files, capsys):
    rc = cli.main(["calibrate", str(files / "imgs" / "a.jpg"), "--checkpoint", str(files / "other.pt"),
                   "--config", "official-tiny"])
    assert rc == 2
    err = [s for s in capsys.readouterr().err.splitlines() if s.strip()]
    assert len(err) == 1 and "does not match" in err[0]
    rc = cli.main(["calibrate", str(files / "imgs" / "a.jpg"), "--checkpoint", str(files / "imgs" / "notes.txt")])
    assert rc == 2
    err = [s for s in capsys.readouterr().err.splitlines() if s.strip()]
    assert len(err) == 1 and "checkpoint" in err[0]


def test_cli_checkpoint_with_invalid_config_is_one_line(files, tmp_path, capsys):
    state = torch.load(files / "tiny.pt", weights_only=True)
    for i, config in enumerate(({**state["config"], "backbone": "resnet101"}, {**state["config"], "hidden_dim": "64"})):
        path = tmp_path / f"bad{i}.pt"
        torch.save({**state, "config": config}, path)
        rc = cli.main(["calibrate", str(files / "imgs" / "a.jpg"), "--checkpoint", str(path)])
        assert rc == 2
        err = [s for s in capsys.readouterr().err.splitlines() if s.strip()]
        assert len(err) == 1 and "invalid model config" in err[0], err


def test_cli_overlay_that_cannot_be_written_keeps_the_calibration(files, tmp_path, capsys):
    (tmp_path / "ov" / "a.png").mkdir(parents=True)  # a folder where the overlay file should go
    out = tmp_path / "out.jsonl"
    rc = cli.main(["calibrate", str(files / "imgs" / "a.jpg"), "--method", "network", "--checkpoint", str(files / "tiny.pt"),
                   "--overlay", str(tmp_path / "ov"), "--json", str(out)])
    assert rc == 2
    (rec,) = _records(out)  # one line: the calibration and the overlay error
    assert "overlay" in rec["error"] and all(k in rec for k in REQUIRED)
    err = [s for s in capsys.readouterr().err.splitlines() if "overlay" in s]
    assert len(err) == 1


def test_cli_classical_reports_its_fallback_and_ignored_network_options(files, tmp_path, capsys):
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((240, 320, 3), 128, np.uint8))
    rc = cli.main(["calibrate", str(blank), "--method", "classical", "--precision", "bf16"])
    assert rc == 0
    captured = capsys.readouterr()
    assert "too_few_lines" in captured.out  # the human line says the values are a fallback
    assert sum("--precision bf16" in s and "ignored" in s for s in captured.err.splitlines()) == 1


def test_cli_without_checkpoint_or_shipped_weights_says_so_and_uses_classical(files, tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("CTRLC_SHIPPED_WEIGHTS", "none")  # as an install without weights/
    out = tmp_path / "out.jsonl"
    rc = cli.main(["calibrate", str(files / "imgs" / "a.jpg"), "--json", str(out)])
    assert rc == 0
    err = capsys.readouterr().err.splitlines()
    assert sum("the classical estimator answers alone" in s for s in err) == 1  # auto, without network weights
    (rec,) = _records(out)
    assert rec["method"] == "auto:classical" and rec["checkpoint"] is None
    rc = cli.main(["calibrate", str(files / "imgs" / "a.jpg"), "--method", "network"])
    assert rc == 2
    assert "--checkpoint" in capsys.readouterr().err


def test_cli_overlay_png(files, tmp_path):
    rc = cli.main(["calibrate", str(files / "imgs"), "--method", "network", "--checkpoint", str(files / "tiny.pt"), "--overlay",
                   str(tmp_path / "ov"), "--no-progress"])
    assert rc == 0
    a = cv2.imread(str(tmp_path / "ov" / "a.png"))
    b = cv2.imread(str(tmp_path / "ov" / "b.png"))
    assert a is not None and a.shape == (480, 640, 3)
    assert b is not None and b.shape == (360, 480, 3)
    src = cv2.imread(str(files / "imgs" / "a.jpg"))
    assert np.abs(a.astype(int) - src.astype(int)).mean() > 1.0  # something was drawn


def test_cli_usage_errors_return_2_and_help_0(capsys):
    assert cli.main([]) == 2
    assert cli.main(["calibrate"]) == 2
    assert cli.main(["calibrate", "x.jpg", "--precision", "fp8"]) == 2
    assert cli.main(["--help"]) == 0
    capsys.readouterr()


def test_adding_a_subcommand_is_one_function(monkeypatch, capsys):
    calls = []

    def add_hello(sub):
        p = sub.add_parser("hello")
        p.set_defaults(func=lambda args: calls.append(args.command) or 0)

    monkeypatch.setattr(cli, "COMMANDS", cli.COMMANDS + [add_hello])
    assert cli.main(["hello"]) == 0 and calls == ["hello"]


def test_missing_output_folders_are_created_and_said_so(files, tmp_path, capsys):
    """One policy in every app: a missing folder of --json / --overlay is created, one line says so."""
    rc = cli.main(["calibrate", str(files / "imgs" / "a.jpg"), "--method", "network", "--checkpoint", str(files / "tiny.pt"), "--no-progress",
                   "--json", str(tmp_path / "new" / "deep" / "out.jsonl"), "--overlay", str(tmp_path / "ov" / "x")])
    err = capsys.readouterr().err.splitlines()
    assert rc == 0 and (tmp_path / "new" / "deep" / "out.jsonl").is_file() and (tmp_path / "ov" / "x" / "a.png").is_file()
    assert f"created folder {tmp_path / 'new'} for --json" in err and f"created folder {tmp_path / 'ov'} for --overlay" in err
    (tmp_path / "file").write_text("x")
    rc = cli.main(["calibrate", str(files / "imgs" / "a.jpg"), "--method", "classical", "--json", str(tmp_path / "file" / "o.jsonl")])
    err = [l for l in capsys.readouterr().err.splitlines() if l.strip()]
    assert rc == 2 and len(err) == 1 and "cannot create folder" in err[0]


def test_cli_overlay_draws_the_horizon_where_the_json_puts_it(files, tmp_path):
    """Positions, not "something was drawn": along the JSON's horizon (its two border points,
    interpolated here) the overlay has the horizon colour; 40 px above it, it does not."""
    from ctrlc_viz import colors

    out = tmp_path / "o.jsonl"
    rc = cli.main(["calibrate", str(files / "imgs" / "a.jpg"), "--method", "classical", "--overlay", str(tmp_path / "ov"),
                   "--json", str(out), "--no-progress"])
    assert rc == 0
    (rec,) = _records(out)
    img = cv2.imread(str(tmp_path / "ov" / "a.png"))[:, :, ::-1].astype(int)
    (x0, y0), (x1, y1) = rec["horizon_px"]
    want = np.array(colors.HORIZON)
    hits = misses = 0
    for x in np.linspace(0.25, 0.75, 9) * rec["width"]:
        y = y0 + (y1 - y0) * (x - x0) / (x1 - x0)
        assert 45 < y < rec["height"] - 5, "the demo scene's horizon is inside the image"
        xi, yi = int(round(x)), int(round(y))
        near = img[yi - 2:yi + 3, xi - 1:xi + 2].reshape(-1, 3)
        hits += int((np.abs(near - want).max(axis=1) <= 40).any())
        misses += int((np.abs(img[yi - 40, xi] - want).max() <= 40))
    assert hits == 9 and misses <= 1  # (a segment of another colour may cross 40 px above)
