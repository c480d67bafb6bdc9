import json

import pytest

from apps.cli import main
from test_dataset import _official_folder


@pytest.fixture(autouse=True)
def no_shipped_weights(monkeypatch):
    """These tests are about ``ctrlc evaluate`` itself: no --checkpoint means the classical
    estimator here, as in an install without weights/ (the shipped default: test_shipped_checkpoint.py)."""
    monkeypatch.setenv("CTRLC_SHIPPED_WEIGHTS", "none")


def test_evaluate_classical_on_an_official_list(tmp_path, capsys):
    lst = _official_folder(tmp_path, n=2, size=(320, 240))
    rc = main(["evaluate", str(lst), "--json", str(tmp_path / "ev.jsonl"), "--no-progress"])
    out = capsys.readouterr()
    assert rc == 0, out.err
    assert "the classical estimator answers alone" in out.err  # auto, the default, without any network weights
    assert "method: auto, data: official, images: 2 scored, 0 failed" in out.out
    assert "horizon AUC" in out.out and "pitch error" in out.out
    rows = [json.loads(l) for l in (tmp_path / "ev.jsonl").read_text().splitlines()]
    assert len(rows) == 3 and rows[-1]["summary"]["n"] == 2 and rows[0]["name"] == "im0.jpg"
    assert rows[0]["fov_error_deg"] is not None and rows[0]["fov_error_deg"] >= 0
    assert 0.0 <= rows[0]["confidence"] <= 1.0 and rows[-1]["summary"]["confidence"]["n"] == 2
    assert "confidence: AUROC" in out.out


def test_evaluate_continues_past_a_missing_image_and_exits_2(tmp_path, capsys):
    lst = _official_folder(tmp_path, n=2, size=(320, 240))
    (tmp_path / "im1.jpg").unlink()
    rc = main(["evaluate", str(lst), "--no-progress"])
    out = capsys.readouterr()
    assert rc == 2
    assert "1 scored, 1 failed of 2" in out.out
    assert sum("im1.jpg" in l for l in out.err.splitlines()) == 1


@pytest.mark.parametrize("arg,msg", [("nowhere.csv", "not found"), ("BADCSV", "cannot tell the format")])
def test_evaluate_bad_dataset_is_one_line_exit_2(tmp_path, capsys, arg, msg):
    (tmp_path / "bad.csv").write_text("a,b\n")
    rc = main(["evaluate", arg.replace("BADCSV", str(tmp_path / "bad.csv")), "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and msg in err[0]


def test_evaluate_york_urban(yud_dir, capsys):
    rc = main(["evaluate", str(yud_dir / "gt.csv"), "--limit", "4", "--no-progress"])
    out = capsys.readouterr().out
    assert rc == 0 and "data: yud, images: 4 scored" in out and "zenith error" in out


def test_build_benchmark_subcommand_reports_bad_input(tmp_path, capsys):
    assert main(["build-benchmark", str(tmp_path / "none"), str(tmp_path / "out")]) == 2
    assert "build_benchmark" in capsys.readouterr().err


def test_evaluate_reports_the_estimators_fallback_status(tmp_path, capsys):
    import cv2
    import numpy as np

    lst = _official_folder(tmp_path, n=2, size=(320, 240))
    img = np.full((240, 320, 3), 40, np.uint8)
    cv2.line(img, (20, 50), (300, 60), (255, 255, 255), 2)  # one line: the estimator falls back
    cv2.imwrite(str(tmp_path / "im1.jpg"), img)
    rc = main(["evaluate", str(lst), "--json", str(tmp_path / "ev.jsonl"), "--no-progress"])
    assert rc == 0, capsys.readouterr().err
    summary = json.loads((tmp_path / "ev.jsonl").read_text().splitlines()[-1])["summary"]
    assert summary["status"].get("too_few_lines") == 1


def test_evaluate_checks_max_side(tmp_path, capsys):
    lst = _official_folder(tmp_path, n=1, size=(320, 240))
    assert main(["evaluate", str(lst), "--max-side", "4", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--max-side" in err[0]


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    import torch

    from ctrlc_core.model import CTRLC, get_config
    from ctrlc_core.model import checkpoint as CK

    path = tmp_path_factory.mktemp("ckpt") / "tiny.pt"
    torch.manual_seed(0)
    CK.save_checkpoint(CTRLC(get_config("official-tiny")).eval(), path)
    return path


def test_evaluate_refine_compare_layers_csv_curve_json(tmp_path, capsys, tiny_checkpoint):
    import csv

    import cv2

    lst = _official_folder(tmp_path, n=2, size=(320, 240))
    out = tmp_path / "o"
    out.mkdir()
    rc = main(["evaluate", str(lst), "--method", "network", "--checkpoint", str(tiny_checkpoint), "--refine", "--compare", "classical",
               "--layers", "--csv", str(out / "e.csv"), "--curve", str(out / "c.png"), "--json", str(out / "e.jsonl"),
               "--no-progress"])
    text = capsys.readouterr()
    assert rc == 0, text.err
    assert "method: network+refine, data: official, images: 2 scored, 0 failed" in text.out
    for label in ("| network | 2 |", "| network+refine | 2 |", "| classical | 2 |", "per decoder layer, network:",
                  "per decoder layer, network+refine:"):
        assert label in text.out, label
    rows = list(csv.DictReader((out / "e.csv").open()))
    assert [r["method"] for r in rows] == ["network"] * 2 + ["network+refine"] * 2 + ["classical"] * 2
    assert rows[2]["refined"] in ("True", "False") and rows[0]["refined"] == "" and float(rows[4]["horizon_error"]) >= 0
    assert rows[4]["vline_accuracy"] != "" and rows[4]["hline_accuracy"] != ""  # official lists give both kinds of labels
    lines = [json.loads(l) for l in (out / "e.jsonl").read_text().splitlines()]
    summary = lines[-1]
    assert len(lines) == 7 and summary["label"] == "network+refine" and summary["method"] == "network"
    assert set(summary["methods"]) == {"network", "network+refine", "classical"}
    assert [len(v) for v in summary["layers"].values()] == [2, 2]  # official-tiny: 2 decoder layers
    assert summary["layers"]["network"][-1]["horizon_auc"] == pytest.approx(summary["methods"]["network"]["horizon_auc"])
    png = cv2.imread(str(out / "c.png"))
    assert png is not None and png.shape == (480, 640, 3) and png.std() > 10  # drawn, not blank


def test_calibrate_refine_says_whether_it_refined(tmp_path, capsys, tiny_checkpoint):
    lst = _official_folder(tmp_path, n=1, size=(320, 240))
    rc = main(["calibrate", str(tmp_path / "im0.jpg"), "--method", "network", "--checkpoint", str(tiny_checkpoint), "--refine", "--json", "-",
               "--no-progress"])
    out = capsys.readouterr().out
    rec = json.loads(out.splitlines()[0])
    assert rc == 0 and isinstance(rec["refined"], bool) and set(rec["refinement"]) >= {"zenith_refined", "horizon_refined", "messages"}
    assert rec["refined"] == (rec["refinement"]["zenith_refined"] or rec["refinement"]["horizon_refined"])
    rc = main(["calibrate", str(tmp_path / "im0.jpg"), "--method", "network", "--checkpoint", str(tiny_checkpoint), "--json", "-", "--no-progress"])
    plain = json.loads(capsys.readouterr().out.splitlines()[0])
    assert rc == 0 and plain["refined"] is False and "refinement" not in plain
    assert lst.exists()


@pytest.mark.parametrize("extra,msg", [(["--compare", "netwrk:x"], "--compare netwrk:x: expected"),
                                       (["--compare", "network:"], "expected classical"),
                                       (["--compare", "network:/no/such.pt"], "--compare network:/no/such.pt"),
                                       (["--curve", "{tmp}/file/c.png"], "cannot write --curve"),
                                       (["--csv", "{tmp}/file/e.csv"], "cannot write --csv")])
def test_evaluate_bad_options_are_one_line_exit_2(tmp_path, capsys, extra, msg):
    lst = _official_folder(tmp_path, n=1, size=(320, 240))
    (tmp_path / "file").write_text("a file where a folder would have to be")
    extra = [a.format(tmp=tmp_path) for a in extra]
    rc = main(["evaluate", str(lst), "--no-progress"] + extra)
    err = [l for l in capsys.readouterr().err.strip().splitlines() if "the classical estimator answers alone" not in l]
    assert rc == 2 and len(err) == 1 and msg in err[0], err


@pytest.mark.parametrize("app", ["label_stepper --dataset", "label_stepper IMAGE --gt", "attention_inspector IMAGE --untrained --config official-tiny --gt"])
def test_a_ground_truth_file_of_no_known_format_names_only_flags_the_app_has(tmp_path, capsys, app):
    """The format error of a debugger app is one line, names the file, and every flag it names is
    one of that app's flags (``ctrlc evaluate`` has --format; the apps do not)."""
    import importlib
    import re

    import cv2
    import numpy as np

    bad = tmp_path / "bad.csv"
    bad.write_text("a,b\n")
    image = tmp_path / "im.png"
    cv2.imwrite(str(image), np.full((60, 80, 3), 128, np.uint8))
    name, *rest = app.split()
    module = importlib.import_module(f"apps.{name}")
    argv = [str(image) if a == "IMAGE" else a for a in rest] + [str(bad), "--save", str(tmp_path / "o.rrd")]
    assert module.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(bad) in err[0] and "cannot tell the format" in err[0]
    options = {o for a in module.build_parser()._actions for o in a.option_strings}
    assert set(re.findall(r"--[a-z][a-z-]*", err[0])) <= options


def test_evaluate_names_its_format_flag_when_it_cannot_tell_the_format(tmp_path, capsys):
    (tmp_path / "bad.csv").write_text("a,b\n")
    assert main(["evaluate", str(tmp_path / "bad.csv"), "--no-progress"]) == 2
    assert "pass --format" in capsys.readouterr().err
