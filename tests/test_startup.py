"""Start-up: the classical route and every ``--help`` leave torch (and the viewers) unimported,
and the network route imports torch without torchvision (``model/resnet.py``). Each check runs in
a fresh interpreter, since the test process itself has imported everything."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import cv2
import pytest

from ctrlc_core.data.demo_scene import load_demo_scene

from conftest import REPO

HEAVY = ("torch", "torchvision", "torch._dynamo", "rerun", "viser", "matplotlib")


def _loaded_after(argv: list[str], **env: str) -> tuple[int, set[str], str]:
    """Run ``apps.cli.main(argv)`` in a fresh interpreter -> (exit code, heavy modules imported, stdout)."""
    code = (f"import json, sys\nfrom apps import cli\ntry:\n    rc = cli.main({argv!r})\nexcept SystemExit as e:\n    rc = e.code\n"
            f"print(json.dumps([rc, [m for m in {HEAVY!r} if m in sys.modules]]), file=sys.stderr)")
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=300,
                       env={**os.environ, **env})
    rc, loaded = json.loads(r.stderr.strip().splitlines()[-1])
    return rc, set(loaded), r.stdout


@pytest.fixture(scope="module")
def image(tmp_path_factory):
    path = tmp_path_factory.mktemp("startup") / "scene.png"
    cv2.imwrite(str(path), load_demo_scene().image[:, :, ::-1])
    return path


@pytest.mark.parametrize("argv", [["--help"], ["calibrate", "--help"], ["evaluate", "--help"], ["train", "--help"],
                                  ["export-checkpoint", "--help"]])
def test_help_imports_nothing_heavy(argv):
    rc, loaded, out = _loaded_after(argv)
    assert rc == 0 and "usage" in out
    assert loaded == set()


def test_classical_route_leaves_torch_unimported(image):
    rc, loaded, out = _loaded_after(["calibrate", str(image), "--method", "classical", "--json", "-"])
    assert rc == 0 and json.loads(out.splitlines()[-1])["method"] == "classical"
    assert loaded == set()


def test_default_route_without_shipped_weights_leaves_torch_unimported(image):
    """An install without weights/ (a wheel): auto answers with the classical estimator, and
    finding that out must not import torch."""
    rc, loaded, out = _loaded_after(["calibrate", str(image), "--json", "-"], CTRLC_SHIPPED_WEIGHTS="none")
    assert rc == 0 and json.loads(out.splitlines()[-1])["method"] == "auto:classical"
    assert loaded == set()


def test_auto_with_the_shipped_weights_loads_no_torch_where_the_classical_estimator_answers(image):
    rc, loaded, out = _loaded_after(["calibrate", str(image), "--json", "-"])
    assert rc == 0 and json.loads(out.splitlines()[-1])["method"] == "auto:classical"
    assert loaded == set()


def test_network_route_imports_torch_without_torchvision_or_dynamo(image):
    rc, loaded, out = _loaded_after(["calibrate", str(image), "--method", "network", "--json", "-"])
    assert rc == 0 and json.loads(out.splitlines()[-1])["method"] == "network"
    assert "torch" in loaded and not {"torchvision", "torch._dynamo", "rerun"} & loaded
