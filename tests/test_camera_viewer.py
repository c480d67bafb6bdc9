"""The camera viewer without a browser: sliders set from Python run the callbacks; the scene,
the 2-D overlay and the readout are checked against formulas written out here (not camera.py)."""

from __future__ import annotations

import os
import re
import socket
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from ctrlc_core import camera
from ctrlc_core.calibrate import build_calibrator
from ctrlc_core.data.synthetic import render_scene
from ctrlc_core.data.view_sources import FixedImageSource, SyntheticSource
from ctrlc_core.data.demo_scene import load_demo_scene
from ctrlc_core.imageio import LoadedImage
from ctrlc_viz import colors, viser_scene
from ctrlc_viz.camera_viewer import CameraViewer, start_server, stop_server
from ctrlc_viz.viser_gui import SourceRequest
from conftest import sigint_default

REPO = Path(__file__).resolve().parents[1]
W, H = 640, 480


# ---------------------------------------------------------------------------------------------
# Independent formulas
# ---------------------------------------------------------------------------------------------


def quat_to_matrix(wxyz) -> np.ndarray:
    w, x, y, z = np.asarray(wxyz, float) / np.linalg.norm(wxyz)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def expected(pitch_deg, roll_deg, vfov_deg, width=W, height=H) -> dict:
    p, r, v = np.radians([pitch_deg, roll_deg, vfov_deg])
    f = height / (2 * np.tan(v / 2))
    y_at = lambda u: height / 2 + f * np.tan(p) / np.cos(r) - np.tan(r) * (u - width / 2)  # noqa: E731
    out = dict(f=f, up=np.array([-np.sin(r) * np.cos(p), -np.cos(r) * np.cos(p), np.sin(p)]),
               forward=np.array([0.0, np.sin(p), -np.cos(p)]), y_at=y_at, hfov=np.degrees(2 * np.arctan(width / (2 * f))),
               horizon=[(0.0, y_at(0.0)), (float(width), y_at(width))], depth=viser_scene.IMAGE_PLANE_HALF_SIDE * f * 2 / min(width, height))
    out["zenith"] = None if abs(p) < 1e-9 else (width / 2 - f * np.sin(r) / np.tan(p), height / 2 - f * np.cos(r) / np.tan(p))
    return out


def readout_columns(text: str) -> dict[str, tuple[str, str]]:
    rows = {}
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 3 and cells[0]:
            rows[cells[0]] = (cells[1], cells[2])
    return rows


def numbers(cell: str) -> list[float]:
    return [float(x) for x in re.findall(r"[-+]?\d+(?:\.\d+)?", cell)]


def world_points(scene, nodes, local) -> np.ndarray:
    """Local camera points -> world, composing the handles' own poses (root, camera frame)."""
    rot = quat_to_matrix(nodes.frame.wxyz)
    centre = np.asarray(scene.root.position) + np.asarray(nodes.frame.position)
    return centre + np.asarray(local, float).reshape(-1, 3) @ rot.T


def check_camera(scene, nodes, pitch_deg, roll_deg, vfov_deg, width=W, height=H) -> None:
    e = expected(pitch_deg, roll_deg, vfov_deg, width, height)
    rot = quat_to_matrix(nodes.frame.wxyz)
    assert np.allclose(rot @ e["up"], [0, 1, 0], atol=1e-6)  # gravity-aligned: the camera's up is world +y
    assert np.allclose(rot @ [0, 0, 1], e["forward"], atol=1e-6)  # yaw 0: looks down -z, tilted by the pitch
    assert np.isclose(nodes.frustum.fov, np.radians(vfov_deg)) and np.isclose(nodes.frustum.aspect, width / height)
    t = np.tan(nodes.frustum.fov / 2)  # viser draws the image plane at scale / cbrt(tan^2 * aspect / 3)
    assert np.isclose(nodes.frustum.scale / np.cbrt(t * t * nodes.frustum.aspect / 3), e["depth"], rtol=1e-6)
    # up arrow: from the camera centre straight up, in the world
    centre = np.asarray(scene.root.position) + np.asarray(nodes.frame.position)
    up_world = world_points(scene, nodes, np.asarray(nodes.up.points)[0])
    assert np.allclose(up_world, [centre, centre + [0, viser_scene.UP_ARROW_LENGTH, 0]], atol=1e-5)
    # horizon: on the image plane, at camera height (the horizon disc), on the line y(u)
    if nodes.horizon.visible:
        local = np.asarray(nodes.horizon.points, float).reshape(-1, 3)
        assert np.allclose(local[:, 2], e["depth"], rtol=1e-5)
        assert np.allclose(world_points(scene, nodes, local)[:, 1], scene.root.position[1] + scene.camera_height, atol=1e-5)
        u = e["f"] * local[:, 0] / local[:, 2] + width / 2
        v = e["f"] * local[:, 1] / local[:, 2] + height / 2
        assert np.allclose(v, e["y_at"](u), atol=1e-3)
        assert np.all((u > -1e-3) & (u < width + 1e-3) & (v > -1e-3) & (v < height + 1e-3))
    else:
        us = np.linspace(0, width, 101)
        assert np.all((e["y_at"](us) < 0) | (e["y_at"](us) > height))
    # zenith ray: along the up line; its dot on the image plane projects to the zenith VP
    end = np.asarray(nodes.zenith_ray.points, float).reshape(2, 3)[1]
    assert np.linalg.norm(np.cross(end, e["up"])) < 1e-5 * np.linalg.norm(end)
    if nodes.zenith_vp.visible:
        dot = np.asarray(nodes.zenith_vp.position, float)
        assert np.isclose(dot[2], e["depth"], rtol=1e-6)
        assert np.allclose(e["f"] * dot[:2] / dot[2] + [width / 2, height / 2], e["zenith"], rtol=1e-6, atol=1e-4)


def check_readout_column(cells: dict, column: int, pitch_deg, roll_deg, vfov_deg, width=W, height=H) -> None:
    e = expected(pitch_deg, roll_deg, vfov_deg, width, height)
    get = lambda row: numbers(cells[row][column])  # noqa: E731
    assert get("pitch")[0] == pytest.approx(pitch_deg, abs=0.006)
    assert get("roll")[0] == pytest.approx(roll_deg, abs=0.006)
    assert get("vertical FoV")[0] == pytest.approx(vfov_deg, abs=0.006)
    assert get("horizontal FoV")[0] == pytest.approx(e["hfov"], abs=0.006)
    assert get("focal")[0] == pytest.approx(e["f"], abs=0.06)
    if e["zenith"] is None or max(abs(c) for c in e["zenith"]) > 1e7:
        assert cells["zenith VP"][column] == "at infinity" or max(abs(c) for c in get("zenith VP")) > 1e6
    else:
        assert get("zenith VP") == pytest.approx(list(e["zenith"]), abs=0.06)
    assert get("horizon left") == pytest.approx(list(e["horizon"][0]), abs=0.06)
    assert get("horizon right") == pytest.approx(list(e["horizon"][1]), abs=0.06)


# ---------------------------------------------------------------------------------------------
# A viewer over a fixed image with GT (the embedded demo scene)
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def calibrator():
    return build_calibrator()[0]


@pytest.fixture(scope="module")
def demo():
    return load_demo_scene()


@pytest.fixture(scope="module")
def fixed_viewer(calibrator, demo):
    source = FixedImageSource("demo", demo.image, W, H, demo.camera)
    viewer = CameraViewer(source, calibrator, port=0)
    viewer.wait_idle()
    yield viewer
    viewer.stop()


def _set(viewer, pitch, roll, vfov):
    viewer.sliders.pitch.value, viewer.sliders.roll.value, viewer.sliders.vfov.value = float(pitch), float(roll), float(vfov)
    assert viewer.wait_idle()


def test_fixed_image_sliders_move_the_prediction(fixed_viewer, demo):
    v, scene = fixed_viewer, fixed_viewer.scene
    rng = np.random.default_rng(12)
    poses = np.concatenate([rng.uniform([-60, -45, 20], [60, 45, 120], (40, 3)), [[0.0, 10.0, 60.0], [60, 45, 20], [-60, -45, 120]]])
    gt = demo.camera
    g_deg = np.degrees([gt.pitch, gt.roll, gt.vfov])
    for pitch, roll, vfov in np.round(poses, 1):
        _set(v, pitch, roll, vfov)
        check_camera(scene, scene.nodes["prediction"], pitch, roll, vfov)
        check_camera(scene, scene.nodes["gt"], *g_deg)
        cells = readout_columns(v.last_readout)
        check_readout_column(cells, 1, pitch, roll, vfov)
        check_readout_column(cells, 0, *g_deg)
        # the prediction's up seen from the GT camera: the thin arrow
        assert np.allclose(np.asarray(scene.prediction_up_at_gt.points)[0, 1],
                           viser_scene.UP_ARROW_LENGTH * expected(pitch, roll, vfov)["up"], atol=1e-5)
        # 2-D: the predicted horizon is drawn in its colour where the formula puts it
        overlay = np.asarray(v.image_panel.image.image)
        s = overlay.shape[1] / W
        y = expected(pitch, roll, vfov)["y_at"](W / 2)
        if 10 < y < H - 10:
            patch = overlay[int(y * s) - 2:int(y * s) + 3, int(W / 2 * s) - 2:int(W / 2 * s) + 3].reshape(-1, 3).astype(int)
            assert np.abs(patch - colors.PREDICTION).max(axis=1).min() < 60
    assert not v._worker.errors


def test_snap_buttons(fixed_viewer, calibrator, demo):
    v, scene = fixed_viewer, fixed_viewer.scene
    _set(v, 30.0, 20.0, 100.0)
    v.sliders.snap.value = "GT"  # a click, as from the browser
    assert v.wait_idle()
    gt = demo.camera
    assert np.allclose(v.sliders.values()[:3], [gt.pitch, gt.roll, gt.vfov])
    assert np.allclose(scene.nodes["prediction"].frame.wxyz, scene.nodes["gt"].frame.wxyz)
    est = calibrator.calibrate(LoadedImage(demo.image, W, H))
    v.sliders.snap.value = "prediction"
    assert v.wait_idle()
    assert np.allclose(np.degrees(v.sliders.values()[:3]), [est.pitch_deg, est.roll_deg, est.vfov_deg])
    check_camera(scene, scene.nodes["prediction"], est.pitch_deg, est.roll_deg, est.vfov_deg)
    assert f"pitch {est.pitch_deg:+.2f}°" in v.last_readout  # the estimate's own line


def test_bad_source_from_the_gui_shows_one_line(fixed_viewer, tmp_path):
    v = fixed_viewer
    (tmp_path / "broken.jpg").write_bytes(b"\xff\xd8\xff\xe0 not a jpeg")
    before = v.frames
    v.load(SourceRequest("image file", path=str(tmp_path / "broken.jpg")))
    assert v.wait_idle()
    status = v.source_panel.status.content
    assert status.startswith("**could not load:**") and "broken.jpg" in status and "\n" not in status
    assert v.frames == before  # the previous source stays


def test_the_network_route_gives_the_prediction(demo, tmp_path):
    import torch

    from ctrlc_core.calibrate import Calibrator
    from ctrlc_core.model import build_model
    from ctrlc_core.model.checkpoint import save_checkpoint

    torch.manual_seed(0)
    path = tmp_path / "tiny.pt"
    save_checkpoint(build_model("official-tiny").eval(), path)
    calibrator, notes = build_calibrator(path, "network")  # the route `ctrlc calibrate --method network --checkpoint` takes
    assert isinstance(calibrator, Calibrator) and notes == []
    viewer = CameraViewer(FixedImageSource("demo", demo.image, W, H, demo.camera), calibrator, port=0)
    try:
        assert viewer.wait_idle()
        est = Calibrator.from_checkpoint(path).calibrate(demo.image)
        assert f"network estimate: pitch {est.pitch_deg:+.2f}°" in viewer.last_readout
        assert f"network, confidence {est.confidence:.2f}" in viewer.last_readout
        check_camera(viewer.scene, viewer.scene.nodes["prediction"], *np.clip(
            [est.pitch_deg, est.roll_deg, est.vfov_deg], [-60, -45, 20], [60, 45, 120]))
    finally:
        viewer.stop()


def test_the_readout_says_which_route_auto_took_and_why(demo):
    from ctrlc_core.auto import AutoCalibrator
    from ctrlc_core.calibrate import ClassicalCalibrator

    viewer = CameraViewer(FixedImageSource("demo", demo.image, W, H, demo.camera), AutoCalibrator(None), port=0)
    try:
        assert viewer.wait_idle()
        alone = ClassicalCalibrator().calibrate(demo.image)
        readout = viewer.last_readout
        assert f"auto estimate: pitch {alone.pitch_deg:+.2f}°" in readout
        assert f"auto:classical, confidence {alone.confidence:.2f} (the classical estimator answered (ok)" in readout
        assert "the only route run)" in readout and "candidates:" not in readout  # said once
    finally:
        viewer.stop()


def test_a_calibrator_failure_is_shown_and_the_sliders_start_at_the_gt(demo):
    class Broken:
        method = "broken"

        def calibrate(self, image):
            raise RuntimeError("no lines\nat all")

    viewer = CameraViewer(FixedImageSource("demo", demo.image, W, H, demo.camera), Broken(), port=0)
    try:
        assert viewer.wait_idle()
        assert "the calibrator failed on this image: no lines at all" in viewer.source_panel.status.content
        check_camera(viewer.scene, viewer.scene.nodes["prediction"], *np.degrees([demo.camera.pitch, demo.camera.roll, demo.camera.vfov]))
    finally:
        viewer.stop()


def test_an_unexpected_worker_error_is_one_line_and_raised_by_wait_idle(demo, calibrator, capsys):
    class Exploding(FixedImageSource):
        def view(self, *args):
            raise ZeroDivisionError("boom\nagain")

    viewer = CameraViewer(Exploding("demo", demo.image, W, H, demo.camera), calibrator, port=0)
    try:
        with pytest.raises(ZeroDivisionError):
            viewer.wait_idle()
        assert viewer.source_panel.status.content == "**error:** ZeroDivisionError: boom again"
        assert capsys.readouterr().err == "camera viewer: error: ZeroDivisionError: boom again\n"
    finally:
        viewer.stop()


# ---------------------------------------------------------------------------------------------
# Re-rendered sources: the sliders set the true camera
# ---------------------------------------------------------------------------------------------


def test_synthetic_sliders_rerender_the_view_and_its_gt(calibrator):
    viewer = CameraViewer(SyntheticSource(5), calibrator, port=0)
    try:
        assert viewer.wait_idle()
        rng = np.random.default_rng(3)
        for pitch, roll, vfov, yaw in np.round(rng.uniform([-60, -45, 20, -180], [60, 45, 120, 180], (3, 4)), 1):
            viewer.sliders.set(camera.CameraGeometry.from_degrees(W, H, pitch, roll, vfov, yaw))
            assert viewer.wait_idle()
            scene = viewer.scene
            check_camera(scene, scene.nodes["gt"], pitch, roll, vfov)
            # the image is the scene rendered from the sliders' camera
            image = render_scene(seed=5, width=W, height=H, pitch=np.radians(pitch), roll=np.radians(roll),
                                 vfov=np.radians(vfov), yaw=np.radians(yaw)).image
            assert np.array_equal(scene._image, image)
            for role in ("gt", "prediction"):  # both frustums show it (the prediction was hidden while it was computed)
                assert np.array_equal(scene.nodes[role].frustum.image, image)
            # the prediction is the calibrator's on that image
            est = calibrator.calibrate(image)
            check_camera(scene, scene.nodes["prediction"], est.pitch_deg, est.roll_deg, est.vfov_deg)
            cells = readout_columns(viewer.last_readout)
            check_readout_column(cells, 0, pitch, roll, vfov)
            check_readout_column(cells, 1, est.pitch_deg, est.roll_deg, est.vfov_deg)
        # snap to GT: back to the seed's own camera
        viewer.snap_to_gt()
        assert viewer.wait_idle()
        first = render_scene(seed=5, width=W, height=H)
        assert np.allclose(viewer.sliders.values(), [first.pitch, first.roll, first.vfov, first.yaw])
        assert np.array_equal(viewer.scene._image, first.image)
    finally:
        viewer.stop()


def test_redraws_coalesce_while_dragging(calibrator):
    viewer = CameraViewer(SyntheticSource(1), calibrator, port=0)
    try:
        viewer.sliders.auto_calibrate.value = False
        assert viewer.wait_idle()
        before = viewer.frames
        for pitch in np.linspace(-20, 20, 30):  # 30 slider events, far faster than renders
            viewer.sliders.pitch.value = float(pitch)
        assert viewer.wait_idle()
        assert 1 <= viewer.frames - before < 30
        check_camera(viewer.scene, viewer.scene.nodes["gt"], 20.0, *np.degrees(viewer.sliders.values()[1:3]))
        assert not viewer.scene.nodes["prediction"].frame.visible  # calibration off: no prediction
    finally:
        viewer.stop()


# ---------------------------------------------------------------------------------------------
# CameraScene alone: offsets, Calibrations, other threads
# ---------------------------------------------------------------------------------------------


def test_camera_scene_at_an_offset_from_other_threads(calibrator, demo):
    server = start_server("127.0.0.1", 0)
    try:
        viser_scene.setup_world(server)
        scene = viser_scene.CameraScene(server, "/pair3", offset=(4.0, 0.0, -2.0))
        cal = calibrator.calibrate(LoadedImage(demo.image, W, H))  # a Calibration is accepted as it is
        scene.update(cal, None, demo.image)
        check_camera(scene, scene.nodes["prediction"], cal.pitch_deg, cal.roll_deg, cal.vfov_deg)
        assert not scene.nodes["gt"].frame.visible and not scene.prediction_up_at_gt.visible
        assert np.allclose(scene.root.position, [4.0, 0.0, -2.0])

        pairs = [(camera.CameraGeometry.from_degrees(W, H, p, p / 2, 60.0), camera.CameraGeometry.from_degrees(W, H, -p, 0.0, 50.0))
                 for p in np.linspace(-40, 40, 81)]
        errors = []

        def hammer(chunk):
            try:
                for gt, pred in chunk:
                    scene.update(pred, gt, demo.image)
            except Exception as err:  # noqa: BLE001
                errors.append(err)

        threads = [threading.Thread(target=hammer, args=(pairs[i::3],)) for i in range(3)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert not errors
        # whatever call came last, its GT and prediction were drawn together
        gt_q = np.asarray(scene.nodes["gt"].frame.wxyz)
        i = int(np.argmin([np.linalg.norm(gt.wxyz - gt_q) for gt, _ in pairs]))
        assert np.allclose(scene.nodes["prediction"].frame.wxyz, pairs[i][1].wxyz, atol=1e-9)
        pitch_deg = np.degrees(pairs[i][0].pitch)
        check_camera(scene, scene.nodes["gt"], pitch_deg, pitch_deg / 2, 60.0)
    finally:
        stop_server(server)


# ---------------------------------------------------------------------------------------------
# The server and the command line
# ---------------------------------------------------------------------------------------------


def test_the_server_listens_on_loopback_only(fixed_viewer):
    psutil = pytest.importorskip("psutil")  # comes with rerun-sdk

    from apps.camera_viewer import parse_args

    assert parse_args([]).host == "127.0.0.1" and fixed_viewer.host == "127.0.0.1"
    port = fixed_viewer.port
    listening = [c for c in psutil.Process().net_connections(kind="inet") if c.status == psutil.CONN_LISTEN and c.laddr.port == port]
    assert listening and {c.laddr.ip for c in listening} == {"127.0.0.1"}
    assert fixed_viewer.url == f"http://127.0.0.1:{port}/"


def _run_app(*args, timeout=120):
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.run([sys.executable, "-m", "apps.camera_viewer", *args], cwd=REPO, env=env, capture_output=True,
                          text=True, timeout=timeout)


def test_strict_port_on_a_taken_port_exits_2_with_one_line():
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        result = _run_app("--port", str(port), "--strict-port", "--exit-after", "30")
    assert result.returncode == 2
    assert result.stderr.strip() == f"camera_viewer: error: port {port} is in use (--strict-port)"
    assert "Traceback" not in result.stdout


@pytest.mark.parametrize("args, fragment", [
    (["--image", "/no/such/file.jpg"], "/no/such/file.jpg: file not found"),
    (["--port", "http"], "not a port number"),
    (["--exit-after", "-3"], "positive number of seconds"),
    (["--seed", "-1"], "must be >= 0"),
    (["--index", "2"], "--index needs --yud"),
    (["--yud", "/no/gt.csv"], "/no/gt.csv: not found"),
    (["--yud", str(REPO / "README.md")], "README.md: not a York Urban gt.csv (give the gt.csv file"),  # the path given
    (["--checkpoint", str(REPO / "README.md"), "--port", "0"], "README.md"),
    (["--image", "a.jpg", "--seed", "3"], "not allowed with"),
])
def test_bad_input_is_one_line_and_exit_2(args, fragment, capsys):
    from apps.camera_viewer import main

    try:
        code = main(args)
    except SystemExit as exc:
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and fragment in err, err


def test_the_app_reports_the_port_it_got_and_exits_after(capsys):
    from apps.camera_viewer import main

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        assert main(["--port", str(port), "--exit-after", "0.2"]) == 0
    out = capsys.readouterr().out
    got = int(re.search(r"serving on port (\d+) instead", out).group(1))
    assert got != port and f"camera viewer: http://127.0.0.1:{got}/ (port {got})" in out
    assert out.rstrip().endswith("camera viewer: stopped")


def test_ctrl_c_stops_cleanly():
    import signal
    import urllib.request

    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.Popen([sys.executable, "-m", "apps.camera_viewer", "--port", "0", "--exit-after", "300"], cwd=REPO, preexec_fn=sigint_default,
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        url = None
        for line in proc.stdout:
            m = re.search(r"(http://127\.0\.0\.1:\d+/)", line)
            if m:
                url = m.group(1)
                break
        assert url, proc.stderr.read()
        with urllib.request.urlopen(url, timeout=30) as page:
            assert page.status == 200
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "Traceback" not in err and out.rstrip().endswith("camera viewer: stopped")


def test_snap_offers_only_the_cameras_there_are(demo):
    """An image without ground truth: the snap row offers the prediction alone."""
    from ctrlc_viz.viser_gui import SNAP_OPTIONS

    viewer = CameraViewer(FixedImageSource("demo", demo.image, W, H, None), build_calibrator()[0], port=0)
    try:
        assert viewer.wait_idle()
        assert tuple(viewer.sliders.snap.options) == ("prediction",) and not viewer.sliders.snap.disabled
    finally:
        viewer.stop()
    viewer = CameraViewer(FixedImageSource("demo", demo.image, W, H, demo.camera), build_calibrator()[0], port=0)
    try:
        assert viewer.wait_idle()
        assert tuple(viewer.sliders.snap.options) == SNAP_OPTIONS
    finally:
        viewer.stop()


def test_a_long_name_wraps_and_reads_back_unchanged():
    from ctrlc_viz.viser_gui import wrappable

    name = "All4Gis__Equirect*Viewer_[1].jpg"
    text = wrappable(name)
    assert "\u200b" in text and "*" not in text.replace("\\*", "")  # breaks, and no bold marker left unescaped
    assert re.sub(r"\\(.)", r"\1", text.replace("\u200b", "")) == name
