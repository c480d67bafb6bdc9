"""``ctrlc colmap``: COLMAP's conventions, the priors written into a real pycolmap database, and
a short structure-from-motion run on a rendered multi-view scene. Each convention is checked
against something computed independently: pycolmap's own functions, the gravity COLMAP's import
writes from EXIF tags, numpy's rot90 of an index grid, and the renderer's true rotations."""

from __future__ import annotations

import hashlib
from pathlib import Path

import cv2
import numpy as np
import pytest

pycolmap = pytest.importorskip("pycolmap", reason="pycolmap is not installed (pip install -e '.[colmap]')")

from apps.cli import main  # noqa: E402
from ctrlc_core.colmap import conventions as C  # noqa: E402
from ctrlc_core.colmap import sfm  # noqa: E402
from ctrlc_core.data.multiview import render_views  # noqa: E402
from ctrlc_core.data.synthetic import render_scene  # noqa: E402


@pytest.fixture(scope="module")
def scene():
    return render_views(5, 4, 480, 360, spacing_m=1.0, vfov_deg=(50.0, 60.0))


def _read(db_path):
    """{name: (camera, pose prior or None)} read with pycolmap alone."""
    db = pycolmap.Database.open(str(db_path))
    try:
        priors = {int(p.corr_data_id.id): p for p in db.read_all_pose_priors()}
        cams = {c.camera_id: c for c in db.read_all_cameras()}
        return {im.name: (cams[im.camera_id], priors.get(int(im.image_id))) for im in db.read_all_images()}
    finally:
        db.close()


def _import(db, images, mode=None) -> None:
    """A database as COLMAP's own import makes it (pycolmap alone)."""
    pycolmap.Database.open(str(db)).close()
    pycolmap.import_images(str(db), str(images), **({} if mode is None else {"camera_mode": mode}))


def _content(path):
    """A hash of every table's rows (SQLite's own dump: opening a database bumps its header's
    change counter, so the file's bytes are no measure)."""
    import sqlite3

    with sqlite3.connect(path) as con:
        return hashlib.sha256("\n".join(con.iterdump()).encode()).hexdigest()


# --- conventions ------------------------------------------------------------------------------


def test_rot90_from_gravity_is_colmaps():
    rng = np.random.default_rng(0)
    for g in rng.normal(size=(200, 3)):
        g /= np.linalg.norm(g)
        assert C.rot90_from_gravity(g) == pycolmap.compute_rot90_from_gravity(g)


def test_rotate_direction_follows_numpy_rot90_of_the_pixel_grid():
    """A pixel's ray before and after np.rot90 of the image (found by turning an index grid)."""
    w, h, f = 64, 48, 40.0
    index = np.arange(w * h).reshape(h, w)
    for k in (1, 2, 3, -1):
        turned = np.rot90(index, k)
        th, tw = turned.shape
        for x, y in ((5, 7), (60, 2), (31, 40)):
            ty, tx = np.argwhere(turned == index[y, x])[0]
            before = np.array([x + 0.5 - w / 2, y + 0.5 - h / 2, f])
            after = np.array([tx + 0.5 - tw / 2, ty + 0.5 - th / 2, f])
            assert np.allclose(C.rotate_direction(before, k), after)


def test_exif_orientation_gravity_matches_colmaps_import(tmp_path):
    from PIL import Image

    folder = tmp_path / "images"
    folder.mkdir()
    image = Image.fromarray(render_scene(3, 96, 64).image)
    for tag in (1, 3, 6, 8):
        exif = Image.Exif()
        exif[0x0112] = tag
        image.save(folder / f"o{tag}.jpg", exif=exif.tobytes())
    db = tmp_path / "database.db"
    _import(db, folder)
    for name, (_, prior) in _read(db).items():
        expected = C.gravity_from_exif_orientation(int(name[1]))
        assert prior is not None and np.allclose(prior.gravity, expected)


def test_umeyama_recovers_a_similarity():
    rng = np.random.default_rng(1)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    rot = q * np.sign(np.linalg.det(q))
    src = rng.normal(size=(10, 3))
    s, r, t = sfm.umeyama(src, 2.5 * src @ rot.T + np.array([1.0, -2.0, 3.0]))
    assert s == pytest.approx(2.5) and np.allclose(r, rot) and np.allclose(t, [1.0, -2.0, 3.0])


def test_views_of_one_position_differ_by_the_rotation_homography():
    """Two views from one place must be one image warped by K2 R2 R1^T K1^-1: the multi-view
    renderer draws one scene, whatever the view."""
    anchor = render_scene(7, 16, 16, clutter=False, edges=False).position + np.array([0.3, 0.0, 2.0])
    a, b = (render_scene(7, 320, 240, pitch=p, roll=r, vfov=np.radians(55), yaw=np.radians(y), clutter=False,
                         noise=False, edges=False, position=anchor) for p, r, y in ((0.05, 0.02, 70), (0.12, -0.05, 62)))
    warped = cv2.warpPerspective(a.image, b.K @ b.R @ a.R.T @ np.linalg.inv(a.K), (320, 240))
    seen = cv2.warpPerspective(np.ones((240, 320), np.uint8), b.K @ b.R @ a.R.T @ np.linalg.inv(a.K), (320, 240),
                               flags=cv2.INTER_NEAREST) > 0
    diff = np.abs(warped.astype(int) - b.image.astype(int)).max(-1)[cv2.erode(seen.astype(np.uint8), np.ones((5, 5))) > 0]
    assert np.mean(diff > 40) < 0.01


# --- the command ------------------------------------------------------------------------------


def test_new_database_gets_true_gravity_and_focal(tmp_path, scene, capsys):
    images = tmp_path / "images"
    scene.write_images(images)
    db = tmp_path / "database.db"
    assert main(["colmap", str(db), "--image-path", str(images), "--camera-mode", "per-image", "--method", "classical",
                 "--no-progress", "--report", str(tmp_path / "report.jsonl")]) == 0
    out = capsys.readouterr()
    assert "gravity priors written for 4 image(s)" in out.err
    read = _read(db)
    assert set(read) == set(scene.names)
    for name, truth in scene.truth.items():
        cam, prior = read[name]
        assert cam.has_prior_focal_length
        assert cam.mean_focal_length() == pytest.approx(truth.focal_px, rel=0.03)
        assert prior is not None and C.angle_deg(prior.gravity, truth.gravity) < 1.0
    assert not list(tmp_path.glob(".database.db.*"))


def test_sideways_jpeg_with_exif_orientation(tmp_path, scene, capsys):
    """Stored turned 90 deg counter-clockwise with EXIF tag 6 (turn clockwise to view): COLMAP's
    import writes gravity (1, 0, 0); the estimate is made upright and carried back, and COLMAP
    would turn the stored image by 3 quarter turns to extract features."""
    from PIL import Image

    images = tmp_path / "images"
    images.mkdir()
    view, truth = scene.views[0], scene.truth[scene.names[0]]
    exif = Image.Exif()
    exif[0x0112] = 6
    Image.fromarray(np.ascontiguousarray(np.rot90(view.image, 1))).save(images / "side.jpg", quality=95, exif=exif.tobytes())
    db = tmp_path / "database.db"
    assert main(["colmap", str(db), "--image-path", str(images), "--method", "classical", "--no-progress"]) == 0
    err = capsys.readouterr().err
    assert "sideways: side.jpg" in err
    cam, prior = _read(db)["side.jpg"]
    expected = C.rotate_direction(truth.gravity, 1)  # validated against np.rot90 above
    assert C.angle_deg(prior.gravity, expected) < 1.5
    assert pycolmap.compute_rot90_from_gravity(prior.gravity) == 3
    assert cam.mean_focal_length() == pytest.approx(truth.focal_px, rel=0.05)
    # --no-rot90: estimated on the stored grid as if upright, a different (wrong) answer, not sideways
    plain = tmp_path / "plain.db"
    assert main(["colmap", str(plain), "--image-path", str(images), "--method", "classical", "--no-progress", "--no-rot90"]) == 0
    assert "sideways" not in capsys.readouterr().err
    assert C.angle_deg(_read(plain)["side.jpg"][1].gravity, expected) > 45.0


def test_existing_priors_stay_unless_overwrite(tmp_path, scene, capsys):
    images = tmp_path / "images"
    scene.write_images(images)
    db = tmp_path / "database.db"
    _import(db, images, pycolmap.CameraMode.PER_IMAGE)
    handle = pycolmap.Database.open(str(db))
    first = min(handle.read_all_images(), key=lambda i: i.image_id)
    cam = handle.read_camera(first.camera_id)
    cam.params = np.array([999.0, *np.asarray(cam.params)[1:]])
    cam.has_prior_focal_length = True
    handle.update_camera(cam)
    prior = pycolmap.PosePrior()
    prior.corr_data_id = first.data_id
    prior.gravity = np.array([0.0, 1.0, 0.0])
    prior.position = np.array([1.0, 2.0, 3.0])
    handle.write_pose_prior(prior)
    handle.close()
    assert main(["colmap", str(db), "--image-path", str(images), "--method", "classical", "--no-progress"]) == 0
    assert "kept the priors already there: focal of 1 camera(s), gravity of 1 image(s)" in capsys.readouterr().err
    cam, kept = _read(db)[first.name]
    assert cam.mean_focal_length() == 999.0 and np.allclose(kept.gravity, [0, 1, 0])
    others = [_read(db)[n] for n in scene.names if n != first.name]
    assert all(c.has_prior_focal_length and p is not None for c, p in others)
    assert main(["colmap", str(db), "--image-path", str(images), "--method", "classical", "--no-progress", "--overwrite"]) == 0
    cam, replaced = _read(db)[first.name]
    truth = scene.truth[first.name]
    assert cam.mean_focal_length() == pytest.approx(truth.focal_px, rel=0.03)
    assert C.angle_deg(replaced.gravity, truth.gravity) < 1.0
    assert np.allclose(replaced.position, [1.0, 2.0, 3.0])  # the position prior is kept


def test_an_interrupted_run_leaves_the_database_as_it_was(tmp_path, scene, monkeypatch):
    from ctrlc_core import calibrate

    images = tmp_path / "images"
    scene.write_images(images)
    db = tmp_path / "database.db"
    _import(db, images)
    before = _content(db)
    calls = []
    real = calibrate.ClassicalCalibrator.calibrate

    def interrupted(self, image):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(self, image)

    monkeypatch.setattr(calibrate.ClassicalCalibrator, "calibrate", interrupted)
    assert main(["colmap", str(db), "--image-path", str(images), "--method", "classical", "--no-progress"]) == 130
    assert _content(db) == before
    fresh = tmp_path / "new.db"
    calls.clear()
    assert main(["colmap", str(fresh), "--image-path", str(images), "--method", "classical", "--no-progress"]) == 130
    assert not fresh.exists() and not list(tmp_path.glob(".new.db.*"))


def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys):
    assert main(["colmap", str(tmp_path / "d.db"), "--image-path", str(tmp_path / "missing")]) == 2
    assert capsys.readouterr().err.strip().count("\n") == 0
    notdb = tmp_path / "notes.db"
    notdb.write_text("not a database")
    (tmp_path / "images").mkdir()
    assert main(["colmap", str(notdb), "--image-path", str(tmp_path / "images"), "--method", "classical"]) == 2
    err = capsys.readouterr().err
    assert "not a readable SQLite database" in err and notdb.read_text() == "not a database"
    import sqlite3

    foreign = tmp_path / "other.db"  # a SQLite file of something else: refused, and left untouched
    with sqlite3.connect(foreign) as con:
        con.execute("CREATE TABLE notes (text TEXT)")
    before = foreign.read_bytes()
    assert main(["colmap", str(foreign), "--image-path", str(tmp_path / "images"), "--method", "classical"]) == 2
    assert "not a COLMAP database (no cameras, images table)" in capsys.readouterr().err
    assert foreign.read_bytes() == before and not Path(f"{foreign}-wal").exists()


# --- structure from motion ----------------------------------------------------------------------


def test_global_mapping_with_our_priors_is_upright(tmp_path):
    """The short version of bench/colmap_priors.py: with gravity and focal priors, COLMAP's global
    mapper returns a model that is upright without any alignment, and right after a similarity."""
    views = render_views(6, 8, 480, 360, spacing_m=0.8, vfov_deg=(50.0, 60.0))
    images = tmp_path / "images"
    views.write_images(images)
    db = tmp_path / "database.db"
    assert main(["colmap", str(db), "--image-path", str(images), "--camera-mode", "per-image", "--method", "classical",
                 "--no-progress"]) == 0
    rec = sfm.reconstruct(db, images, tmp_path / "sparse", mapper="global", num_threads=1)
    errors = sfm.reconstruction_errors(rec, views.truth)
    assert errors.registered >= 7
    assert errors.alignment_rms_m < 0.2
    assert np.median(errors.upright_deg) < 1.5
    assert np.median(errors.gravity_deg) < 1.0
    assert np.median(errors.focal_rel) < 0.03


def test_a_shared_camera_gets_one_focal_and_gravity_that_agrees(tmp_path, capsys):
    views = render_views(8, 3, 480, 360, spacing_m=1.0, vfov_deg=(55.0, 55.0))
    images = tmp_path / "images"
    views.write_images(images)
    db = tmp_path / "database.db"
    assert main(["colmap", str(db), "--image-path", str(images), "--camera-mode", "single", "--method", "classical",
                 "--no-progress", "--report", str(tmp_path / "r.jsonl")]) == 0
    read = _read(db)
    cams = {cam.camera_id for cam, _ in read.values()}
    assert len(cams) == 1
    focal = next(iter(read.values()))[0].mean_focal_length()
    assert focal == pytest.approx(views.views[0].focal_px, rel=0.03)
    for name, truth in views.truth.items():
        assert C.angle_deg(read[name][1].gravity, truth.gravity) < 1.0
    import json

    rows = [json.loads(line) for line in (tmp_path / "r.jsonl").read_text().splitlines()]
    assert all(r["focal_px"] == pytest.approx(focal) for r in rows)  # the report shows what was written


def test_colmaps_exif_axis_gravity_is_replaced_and_dry_run_touches_nothing(tmp_path, scene, capsys):
    from PIL import Image

    images = tmp_path / "images"
    images.mkdir()
    exif = Image.Exif()
    exif[0x0112] = 1
    Image.fromarray(scene.views[1].image).save(images / "up.jpg", quality=95, exif=exif.tobytes())
    db = tmp_path / "database.db"
    _import(db, images)  # as colmap feature_extractor does: gravity (0, 1, 0) from the tag
    assert np.allclose(_read(db)["up.jpg"][1].gravity, [0, 1, 0])
    files = sorted(tmp_path.glob("database.db*"))
    before = [f.read_bytes() for f in files]
    assert main(["colmap", str(db), "--image-path", str(images), "--method", "classical", "--no-progress", "--dry-run"]) == 0
    assert sorted(tmp_path.glob("database.db*")) == files and [f.read_bytes() for f in files] == before
    capsys.readouterr()
    assert main(["colmap", str(db), "--image-path", str(images), "--method", "classical", "--no-progress"]) == 0
    assert "replaced 1 gravity prior(s) that COLMAP's import had set from EXIF" in capsys.readouterr().err
    truth = scene.truth[scene.names[1]]
    assert C.angle_deg(_read(db)["up.jpg"][1].gravity, truth.gravity) < 1.0


def test_a_locked_database_is_one_line_and_unchanged(tmp_path, scene, capsys):
    import sqlite3

    images = tmp_path / "images"
    scene.write_images(images)
    db = tmp_path / "database.db"
    _import(db, images)
    before = _content(db)
    holder = sqlite3.connect(db, timeout=0)
    holder.execute("BEGIN EXCLUSIVE")
    try:
        assert main(["colmap", str(db), "--image-path", str(images), "--method", "classical", "--no-progress"]) == 2
    finally:
        holder.rollback()
        holder.close()
    err = capsys.readouterr().err
    assert "cannot write now" in err and "Traceback" not in err
    assert _content(db) == before


def test_real_photos_exif_focal_kept_or_estimated_with_no_exif(tmp_path, yud_dir, capsys):
    """York Urban JPEGs carry an EXIF focal, which COLMAP's import marks as the camera's prior:
    kept by default, replaced by the estimate with --no-exif (compared with gt.csv's focal)."""
    import csv
    import shutil

    with open(yud_dir / "gt.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))[:3]
    images = tmp_path / "images"
    images.mkdir()
    for row in rows:
        shutil.copy(next(yud_dir.rglob(f"{row['name']}.jpg")), images)
    true_focal = float(np.median([float(r["focal_px"]) for r in rows]))
    kept, estimated = tmp_path / "kept.db", tmp_path / "estimated.db"
    assert main(["colmap", str(kept), "--image-path", str(images), "--camera-mode", "single", "--no-progress"]) == 0
    assert "kept the EXIF focal COLMAP's import read" in capsys.readouterr().err
    assert main(["colmap", str(estimated), "--image-path", str(images), "--camera-mode", "single", "--no-exif",
                 "--no-progress"]) == 0
    assert "focal priors written for 1 camera(s) (estimated)" in capsys.readouterr().err
    f_kept = next(iter(_read(kept).values()))[0].mean_focal_length()
    f_est = next(iter(_read(estimated).values()))[0].mean_focal_length()
    assert f_est != pytest.approx(f_kept, rel=1e-3)
    assert f_est == pytest.approx(true_focal, rel=0.08)
    for cam, prior in _read(estimated).values():
        assert cam.has_prior_focal_length and prior is not None
