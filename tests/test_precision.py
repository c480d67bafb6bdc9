"""Precision that degrades and never crashes: bf16 / mixed run as fp32 where the CPU has no bf16
kernels, say so in one line, and report the precision that ran.

The "unsupported" branch is forced on every machine two ways: ``CTRLC_BF16=off`` (in process),
and oneDNN and ATen capped to AVX2 (``ONEDNN_MAX_CPU_ISA=AVX2 ATEN_CPU_CAPABILITY=avx2``) in a
subprocess, which is what an AVX2-only CPU is to torch: there a bf16 convolution raises
"bf16 path needs the cpu support avx_ne_convert or avx512bw, avx512vl and avx512dq".
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys

import cv2
import numpy as np
import pytest
import torch

from ctrlc_core import calibrate as C
from ctrlc_core import precision as PR
from ctrlc_core.data.demo_scene import load_demo_scene
from ctrlc_core.model import CTRLC, get_config
from ctrlc_core.model import checkpoint as CK

from conftest import REPO, bf16_missing_reason, requires_bf16

AVX2_ONLY = {"ONEDNN_MAX_CPU_ISA": "AVX2", "ATEN_CPU_CAPABILITY": "avx2"}


@pytest.fixture(scope="module")
def tiny_model():
    torch.manual_seed(0)
    return CTRLC(get_config("official-tiny")).eval()


@pytest.fixture(scope="module")
def scene():
    return load_demo_scene()


@pytest.mark.parametrize("requested", ["bf16", "mixed"])
def test_forced_unsupported_runs_fp32_and_says_so(tiny_model, scene, monkeypatch, requested):
    monkeypatch.setenv(PR.BF16_ENV, "off")
    cal = C.Calibrator(tiny_model, precision=requested)
    assert (cal.precision, cal.requested_precision) == ("fp32", requested)
    assert len(cal.notes) == 1 and "runs as fp32" in cal.notes[0] and "\n" not in cal.notes[0]
    got = cal.calibrate(scene.image)
    assert got.precision == "fp32" and got.extras["precision_requested"] == requested
    monkeypatch.delenv(PR.BF16_ENV)
    want = C.Calibrator(tiny_model, precision="fp32").calibrate(scene.image)  # fp32 itself: the same numbers
    assert (got.pitch_deg, got.roll_deg, got.vfov_deg) == (want.pitch_deg, want.roll_deg, want.vfov_deg)
    np.testing.assert_array_equal(got.horizon_px, want.horizon_px)
    assert "precision_requested" not in want.extras and not C.Calibrator(tiny_model).notes


def test_fp32_request_never_probes_or_notes(monkeypatch):
    def probe(device_type):
        raise AssertionError("probed")

    monkeypatch.delenv(PR.BF16_ENV, raising=False)
    monkeypatch.setattr(PR, "_probe", probe)
    assert PR.resolve_precision("fp32") == ("fp32", None)
    with pytest.raises(AssertionError, match="probed"):  # bf16 does ask
        PR.resolve_precision("bf16")


def test_a_bad_override_is_one_line_everywhere(monkeypatch, tmp_path, tiny_model, scene, capsys):
    from apps import cli

    monkeypatch.setenv(PR.BF16_ENV, "maybe")
    with pytest.raises(PR.PrecisionError, match="CTRLC_BF16 must be auto, on or off"):
        PR.bf16_support()
    CK.save_checkpoint(tiny_model, tmp_path / "tiny.pt")
    cv2.imwrite(str(tmp_path / "s.png"), scene.image[:, :, ::-1])
    rc = cli.main(["calibrate", str(tmp_path / "s.png"), "--method", "network", "--checkpoint", str(tmp_path / "tiny.pt"), "--precision", "bf16"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "CTRLC_BF16" in err[0]
    rc = cli.main(["train", "--config", "cpu-small", "--set", "model=official-tiny", "--precision", "bf16",
                   "--out", str(tmp_path / "run"), "--max-steps", "1", "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and "CTRLC_BF16 must be" in err[-1] and "Traceback" not in "\n".join(err)


def test_build_calibrator_passes_the_note_on(tmp_path, tiny_model, monkeypatch):
    CK.save_checkpoint(tiny_model, tmp_path / "tiny.pt")
    monkeypatch.setenv(PR.BF16_ENV, "off")
    calibrator, notes = C.build_calibrator(str(tmp_path / "tiny.pt"), precision="bf16")
    assert calibrator.precision == "fp32" and sum("runs as fp32" in n for n in notes) == 1


@requires_bf16
def test_native_bf16_is_kept(tiny_model, scene):
    assert PR.bf16_support("cpu").ok
    cal = C.Calibrator(tiny_model, precision="bf16")
    assert cal.precision == "bf16" and not cal.notes
    assert cal.calibrate(scene.image).precision == "bf16"


def _run_avx2(args, tmp_path):
    env = {**os.environ, **AVX2_ONLY, "RERUN_ANALYTICS": "off"}
    env.pop(PR.BF16_ENV, None)
    return subprocess.run([sys.executable, "-m", "apps.cli", *args], cwd=REPO, env=env, capture_output=True, text=True,
                          timeout=300)


@pytest.mark.skipif(platform.machine().lower() not in ("x86_64", "amd64"), reason="the AVX2 cap is an x86-64 setting")
def test_cli_bf16_on_an_avx2_only_cpu_runs_fp32(tmp_path, tiny_model, scene):
    """The real unsupported branch (torch's own query says no): calibrate answers, in fp32."""
    CK.save_checkpoint(tiny_model, tmp_path / "tiny.pt")
    img = tmp_path / "scene.png"
    cv2.imwrite(str(img), scene.image[:, :, ::-1])
    probe = subprocess.run([sys.executable, "-c", "import torch; print(torch.ops.mkldnn._is_mkldnn_bf16_supported())"],
                           env={**os.environ, **AVX2_ONLY}, capture_output=True, text=True, timeout=120)
    assert probe.stdout.strip() == "False", probe.stdout + probe.stderr  # the cap works: torch sees no bf16
    runs = {}
    for prec in ("bf16", "mixed", "fp32"):
        r = _run_avx2(["calibrate", str(img), "--method", "network", "--checkpoint", str(tmp_path / "tiny.pt"), "--precision", prec,
                       "--json", "-", "--no-progress"], tmp_path)
        assert r.returncode == 0, r.stderr
        runs[prec] = (json.loads(r.stdout.strip().splitlines()[-1]), r.stderr)
    for prec in ("bf16", "mixed"):
        rec, err = runs[prec]
        assert rec["precision"] == "fp32" and rec["precision_requested"] == prec
        assert sum("runs as fp32" in line for line in err.splitlines()) == 1
        assert rec["pitch_deg"] == runs["fp32"][0]["pitch_deg"] and rec["horizon_px"] == runs["fp32"][0]["horizon_px"]
    assert "runs as fp32" not in runs["fp32"][1]


def test_bf16_missing_reason_agrees_with_torch():
    native = bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    assert (bf16_missing_reason() is None) == native or os.environ.get(PR.BF16_ENV) in ("on", "off")
