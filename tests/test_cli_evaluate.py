import json

import pytest

from apps.cli import main
from test_dataset import _official_folder


def test_evaluate_classical_on_an_official_list(tmp_path, capsys):
    lst = _official_folder(tmp_path, n=2, size=(320, 240))
    rc = main(["evaluate", str(lst), "--json", str(tmp_path / "ev.jsonl"), "--no-progress"])
    out = capsys.readouterr()
    assert rc == 0, out.err
    assert "no trained weights given" in out.err
    assert "method: classical, data: official, images: 2 scored, 0 failed" in out.out
    assert "horizon AUC" in out.out and "pitch error" in out.out
    rows = [json.loads(l) for l in (tmp_path / "ev.jsonl").read_text().splitlines()]
    assert len(rows) == 3 and rows[-1]["summary"]["n"] == 2 and rows[0]["name"] == "im0.jpg"
    assert rows[0]["fov_error_deg"] is not None and rows[0]["fov_error_deg"] >= 0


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
