import cv2
import numpy as np
import pytest

from apps import label_demo
from ctrlc_core.demo_scene import ASSET_DIR, load_demo_scene


def _grid_image(path):
    img = np.full((240, 320, 3), 40, np.uint8)
    for x in range(20, 320, 40):
        cv2.line(img, (x, 10), (x + 10, 230), (230, 230, 230), 2)
    for y in range(20, 240, 40):
        cv2.line(img, (5, y), (315, y + 8), (200, 200, 200), 2)
    cv2.imwrite(str(path), img)


def test_demo_on_a_given_image_writes_overlay(tmp_path, capsys):
    _grid_image(tmp_path / "grid.png")
    rc = label_demo.main(["--image", str(tmp_path / "grid.png"), "--pitch-deg", "2", "--roll-deg", "1", "--vfov-deg", "60", "--out", str(tmp_path / "o")])
    out = capsys.readouterr().out
    assert rc == 0
    assert "1. candidates" in out and "7. labels" in out and "status:" in out
    png = cv2.imread(str(tmp_path / "o" / "labels_overlay.png"))
    assert png is not None and png.shape == (240, 320, 3)


@pytest.mark.parametrize(
    "argv,message",
    [
        (["--image", "missing.jpg", "--pitch-deg", "0", "--roll-deg", "0", "--vfov-deg", "60"], "image not found"),
        (["--image", "x.jpg"], "missing --pitch-deg"),
        (["--image", "BAD", "--pitch-deg", "0", "--roll-deg", "0", "--vfov-deg", "60"], "not a readable image"),
        (["--image", "GOOD", "--pitch-deg", "0", "--roll-deg", "0", "--vfov-deg", "500"], "--vfov-deg"),
        (["--image", "HALF", "--pitch-deg", "0", "--roll-deg", "0", "--vfov-deg", "60"], "truncated"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, argv, message):
    (tmp_path / "bad.jpg").write_bytes(b"not an image")
    _grid_image(tmp_path / "good.png")
    cv2.imwrite(str(tmp_path / "full.jpg"), cv2.imread(str(tmp_path / "good.png")))
    data = (tmp_path / "full.jpg").read_bytes()
    (tmp_path / "half.jpg").write_bytes(data[: len(data) // 2])
    argv = [a.replace("BAD", str(tmp_path / "bad.jpg")).replace("GOOD", str(tmp_path / "good.png")).replace("HALF", str(tmp_path / "half.jpg")) for a in argv]
    assert label_demo.main(argv + ["--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1


@pytest.mark.skipif(not (ASSET_DIR / "demo_scene.png").exists(), reason="demo asset not generated")
def test_embedded_demo_scene_labels_match_its_true_vps():
    scene = load_demo_scene()
    assert scene.image.shape == (scene.camera.height, scene.camera.width, 3)
    from ctrlc_core import labels as LB
    from ctrlc_core import lines as L
    from ctrlc_core.camera import intrinsics_normalized
    from ctrlc_core.metrics import matched_direction_errors_deg

    ls = L.extract_lines(scene.image)
    tr = LB.trace_labels(ls.lines, ls.lengths, scene.camera.zenith_vp, scene.camera.horizon)
    assert tr.status == "ok"
    k_inv = np.linalg.inv(intrinsics_normalized(scene.camera.focal_n))
    errors = matched_direction_errors_deg(tr.horizontal_vps @ k_inv.T, scene.true_horizontal_vps @ k_inv.T)
    assert errors.max() < 3.0
