import cv2
import numpy as np
import pytest
import torch
from scipy.io import savemat

from ctrlc_core import camera
from ctrlc_core import labels as LB
from ctrlc_core import lines as L
from ctrlc_core.data import formats as F
from ctrlc_core.metrics import horizon_errors
from ctrlc_core.data.dataset import CalibrationDataset, DatasetOptions, SampleError, collate
from ctrlc_core.preprocess import network_input
from ctrlc_core.losses import CTRLCCriterion
from ctrlc_core.model import build_model


def _draw_scene(path, cam: camera.CameraGeometry, seed=0):
    """Segments towards the true zenith VP and two horizontal VPs, drawn into an image."""
    rng = np.random.default_rng(seed)
    rot = cam.rotation @ camera.rotation_world_to_camera(0.0, 0.0, np.radians(30)).T
    k_n = camera.intrinsics_normalized(cam.focal_n)
    vps = [cam.zenith_vp, k_n @ rot[:, 0], k_n @ rot[:, 2]]
    img = np.full((cam.height, cam.width, 3), 30, np.uint8)
    for vp in vps:
        for _ in range(25):
            p = rng.uniform(-0.8, 0.8, 2)
            d = camera.unit(vp[:2] - p * vp[2])
            q = p + rng.uniform(0.1, 0.3) * d
            a, b = camera.normalized_to_pixels(np.stack([p, q]), cam.width, cam.height)
            cv2.line(img, tuple(np.round(a).astype(int)), tuple(np.round(b).astype(int)), (235, 235, 235), 2, cv2.LINE_AA)
    cv2.imwrite(str(path), img)
    return camera.unit(np.stack(vps[1:]))


def _official_folder(tmp_path, n=2, size=(320, 240)):
    w, h = size
    rows = []
    for i in range(n):
        cam = camera.CameraGeometry.from_degrees(w, h, 5.0 * i - 3, 4.0 - 3 * i, 60.0)
        hv = _draw_scene(tmp_path / f"im{i}.jpg", cam, seed=i)
        segs = L.detect_segments_px(cv2.imread(str(tmp_path / f"im{i}.jpg")))
        F.write_line_file(tmp_path / f"im{i}_line.csv", segs)
        hv_px = camera.normalized_to_pixels(hv[:, :2] / hv[:, 2:], w, h).reshape(-1)
        rows.append(f"im{i}.jpg,im{i}_line.csv,{np.degrees(cam.vfov)},{5.0 * i - 3},{4.0 - 3 * i},{cam.focal_px}," + ",".join(f"{v}" for v in hv_px))
    (tmp_path / "list.csv").write_text("\n".join(rows) + "\n")
    return tmp_path / "list.csv"


def test_official_list_loader_and_dataset(tmp_path):
    csv_path = _official_folder(tmp_path)
    records = F.load_official_list(csv_path, image_size=None)
    assert len(records) == 2 and records[0].has >= {"pitch_roll", "fov", "zenith", "horizon", "horizontal_vps"}
    ds = CalibrationDataset(records, DatasetOptions(input_size=(128, 96), num_lines=64))
    s = ds[0]
    assert s["image"].shape == (3, 96, 128) and s["lines"].shape == (64, 3) and s["line_mask"].shape == (64,)
    assert s["org_img"].shape == (240, 320, 3) and s["org_segs_px"].shape == (64, 4)
    cam = camera.CameraGeometry.from_degrees(320, 240, -3.0, 4.0, 60.0)
    assert np.allclose(s["zvp"].numpy(), cam.zenith_vp, atol=1e-6)
    assert np.isclose(s["fovy"].item(), cam.vfov, atol=1e-6)
    assert np.isclose(s["focal"].item(), cam.focal_n, rtol=1e-6)
    # labels come from the label module, against the listed pseudo VPs
    lines = s["lines"].numpy().astype(np.float64)[s["line_mask"].numpy()]
    expected = LB.label_against_any(lines, records[0].horizontal_vps)
    assert np.array_equal(s["hline_labels"].numpy()[s["line_mask"].numpy()], expected)
    assert (s["vline_labels"].numpy() == 1).sum() >= 10 and (s["hline_labels"].numpy() == 1).sum() >= 10
    # deterministic per (seed, index)
    assert torch.equal(ds[0]["lines"], s["lines"]) and not torch.equal(CalibrationDataset(records, ds.options, seed=1)[0]["lines"], s["lines"])


def test_batch_trains_a_tiny_model_without_nan(tmp_path):
    records = F.load_official_list(_official_folder(tmp_path), image_size=None)
    ds = CalibrationDataset(records, DatasetOptions(input_size=(128, 96), num_lines=32))
    batch = collate([ds[0], ds[1]])
    assert batch["image"].shape == (2, 3, 96, 128) and batch["hvps"].shape == (2, 2, 3)
    model = build_model("official-tiny")
    out = model(batch["image"], batch["lines"], batch["line_mask"])
    loss, terms = CTRLCCriterion()(out, batch)
    assert torch.isfinite(loss) and "loss_hline_ce" in terms
    loss.backward()


def test_keep_aspect_pads_and_masks():
    image = np.full((100, 300, 3), 200, np.uint8)
    pixel, mask = network_input(image, (128, 128), keep_aspect=True)
    assert pixel.shape == (3, 128, 128)
    assert not mask[:43].any() and mask[43:].all()  # 300x100 -> 128x43, padded below
    pixel, mask = network_input(image, (128, 128), keep_aspect=False)
    assert not mask.any()


def test_pseudo_vps_computed_when_the_record_has_none(tmp_path):
    cam = camera.CameraGeometry.from_degrees(320, 240, 6.0, -3.0, 55.0)
    true_hvps = _draw_scene(tmp_path / "a.png", cam)
    rec = F.ImageRecord(tmp_path / "a.png", "a", pitch=cam.pitch, roll=cam.roll, vfov=cam.vfov)
    s = CalibrationDataset([rec], DatasetOptions(input_size=(64, 64), num_lines=128))[0]
    assert s["num_hvps"] == 2
    k_inv = np.linalg.inv(camera.intrinsics_normalized(cam.focal_n))
    from ctrlc_core.metrics import horizon_errors, matched_direction_errors_deg

    assert matched_direction_errors_deg(s["hvps"].numpy() @ k_inv.T, true_hvps @ k_inv.T).max() < 3.0


def test_bad_samples_raise_or_skip(tmp_path):
    cv2.imwrite(str(tmp_path / "blank.png"), np.zeros((50, 50, 3), np.uint8))
    (tmp_path / "broken.jpg").write_bytes(b"not an image at all")
    cam = camera.CameraGeometry.from_degrees(160, 120, 0.0, 0.0, 60.0)
    _draw_scene(tmp_path / "good.png", cam)
    recs = [F.ImageRecord(tmp_path / n, n, pitch=0.0, roll=0.0, vfov=cam.vfov) for n in ("missing.jpg", "broken.jpg", "blank.png", "good.png")]
    ds = CalibrationDataset(recs, DatasetOptions(input_size=(32, 32), num_lines=16))
    for i, msg in enumerate(["file not found", "not a readable image", "no line segments"]):
        with pytest.raises(SampleError, match=msg) as err:
            ds[i]
        assert recs[i].name in str(err.value)
    skipping = CalibrationDataset(recs, DatasetOptions(input_size=(32, 32), num_lines=16, on_error="skip"))
    with pytest.warns(UserWarning, match="skipped"):
        assert skipping[0]["name"] == "good.png"
    assert len(skipping.skipped) == 3
    report = skipping.skip_report()
    assert report.startswith("skipped 3 of 4 images") and "missing.jpg" in report


def test_york_urban_loaders(tmp_path, yud_dir):
    from_csv = F.load_york_urban(yud_dir / "gt.csv")
    assert len(from_csv) == 51 and from_csv[0].has >= {"zenith", "horizon", "horizontal_vps", "fov"}
    # the original .mat layout, rebuilt for one image from the CSV values
    rec = F.read_york_urban_csv(yud_dir / "gt.csv")[0]
    (tmp_path / rec.name).mkdir()
    savemat(tmp_path / "cameraParameters.mat", {"focal": 6.05317, "pixelSize": 0.00896875, "pp": np.array([[rec.K[0, 2] + 1, rec.K[1, 2] + 1]])})
    dirs = np.stack([rec.horizontal_dirs[0], rec.zenith_dir, rec.horizontal_dirs[1]]) * np.array([1, -1, 1])
    savemat(tmp_path / rec.name / f"{rec.name}GroundTruthVP_Orthogonal_CamParams.mat", {"vp_orthogonal": dirs.T})
    (back,) = F.load_york_urban(tmp_path)
    assert np.allclose(back.zenith_vp, from_csv[0].zenith_vp, atol=1e-6) and np.allclose(back.horizon, from_csv[0].horizon, atol=1e-6)
    assert back.horizon_nonorthogonal is None  # no non-orthogonal fit in this folder
    b_dirs = np.stack([rec.horizontal_dirs_nonorthogonal[0], rec.zenith_dir, rec.horizontal_dirs_nonorthogonal[1]]) * np.array([1, -1, 1])
    savemat(tmp_path / rec.name / f"{rec.name}GroundTruthVP_CamParams.mat", {"vp": b_dirs.T})
    (back,) = F.load_york_urban(tmp_path)
    assert abs(abs(back.horizon_nonorthogonal @ from_csv[0].horizon_nonorthogonal) - 1) < 1e-9


def test_york_urban_second_horizon_goes_through_the_nonorthogonal_vps(yud_dir):
    """Definition (b): the line through the two horizontal VPs of gt_nonorthogonal.csv, projected
    here with the README's formula (y-up frame) straight from the CSV columns."""
    import csv

    records = {r.name: r for r in F.load_york_urban(yud_dir / "gt.csv")}
    with open(yud_dir / "gt_nonorthogonal.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == len(records) == 51
    gaps = []
    for row in rows:
        rec = records[row["name"]]
        f, cx, cy = float(row["focal_px"]), float(row["cx"]), float(row["cy"])
        line_px = rec.horizon_nonorthogonal @ camera.normalization_matrix(rec.width, rec.height)  # l_px = Nᵀ l_n
        line_px = line_px / np.linalg.norm(line_px[:2])
        for key in ("hvp1", "hvp2"):
            dx, dy, dz = (float(row[f"{key}_{a}"]) for a in "xyz")
            u, v = cx + f * dx / dz, cy - f * dy / dz
            assert abs(line_px @ np.array([u, v, 1.0])) < 1e-6 * max(1.0, abs(u), abs(v))
        gaps.append(horizon_errors(rec.horizon_nonorthogonal, rec.horizon, rec.width, rec.height)[0])
    # the two definitions differ, by up to a few percent of the height (measured: 35 px at most)
    assert 0 < np.median(gaps) and np.max(gaps) < 0.1


def test_ecd_hlw_and_folder_loaders(tmp_path):
    cam = camera.CameraGeometry.from_degrees(320, 240, 4.0, 3.0, 60.0)
    _draw_scene(tmp_path / "1.jpg", cam)
    # ECD: homogeneous line in 1-based pixels
    line_px0 = cam.horizon @ camera.normalization_matrix(320, 240)  # l_px = N^T l_n
    a, b, c = line_px0
    savemat(tmp_path / "1hor.mat", {"horizon": np.array([[a], [b], [c - a - b]])})
    (ecd,) = F.load_ecd(tmp_path)
    assert ecd.has == {"horizon"} and ecd.horizon is None
    ecd.with_size(320, 240)
    assert abs(abs(ecd.horizon @ cam.horizon) - 1) < 1e-9
    # HLW: centred, y up
    pts = cam.horizon_px - np.array([160.0, 120.0])
    (tmp_path / "hlw.csv").write_text(f"1.jpg,{pts[0, 0]},{-pts[0, 1]},{pts[1, 0]},{-pts[1, 1]}\n")
    (hlw,) = F.load_hlw(tmp_path / "hlw.csv")
    hlw.with_size(320, 240)
    assert abs(abs(hlw.horizon @ cam.horizon) - 1) < 1e-9
    # a horizon-only record still gives a sample, with ignored line labels
    s = CalibrationDataset([hlw], DatasetOptions(input_size=(32, 32), num_lines=16))[0]
    assert "hl" in s and "zvp" not in s and np.all(s["vline_labels"].numpy() == -1)
    folder = F.load_image_folder(tmp_path)
    assert [r.name for r in folder] == ["1.jpg"] and folder[0].has == frozenset()
    with pytest.raises(F.DatasetFormatError, match="hlw.csv:1"):
        (tmp_path / "hlw.csv").write_text("1.jpg,1,2\n")
        F.load_hlw(tmp_path / "hlw.csv")


def test_official_list_without_line_files(tmp_path):
    cv2.imwrite(str(tmp_path / "a.jpg"), np.zeros((640, 640, 3), np.uint8))
    (tmp_path / "l.csv").write_text("a.jpg,,60,1,2,554.3,10,300,600,310\n")
    (rec,) = F.load_official_list(tmp_path / "l.csv")
    assert rec.line_file is None and rec.image_path == tmp_path / "a.jpg"
    assert rec.horizontal_vps.shape == (2, 3)


def test_truncated_jpeg_is_a_sample_error(tmp_path):
    cam = camera.CameraGeometry.from_degrees(160, 120, 0.0, 0.0, 60.0)
    _draw_scene(tmp_path / "full.jpg", cam)
    data = (tmp_path / "full.jpg").read_bytes()
    (tmp_path / "half.jpg").write_bytes(data[: len(data) // 2])
    rec = F.ImageRecord(tmp_path / "half.jpg", "half.jpg", pitch=0.0, roll=0.0, vfov=cam.vfov)
    with pytest.raises(SampleError, match="truncated"):
        CalibrationDataset([rec], DatasetOptions(input_size=(32, 32), num_lines=16))[0]


@pytest.mark.parametrize("seed", [0, 4])
def test_vertical_subset_feeds_vertical_lines_but_labels_from_all(seed):
    """With the near-vertical subset as input, the pseudo horizontal VPs still come from all
    segments (before the fix they came from the vertical ones only: 0-2 VPs, 4-80 deg off)."""
    from ctrlc_core.data.synthetic import render_scene
    from ctrlc_core.metrics import matched_direction_errors_deg

    sc = render_scene(seed=seed, width=640, height=480)
    rec = F.ImageRecord(name=f"scene{seed}", pitch=sc.pitch, roll=sc.roll, vfov=sc.vfov, image=sc.image)
    s = CalibrationDataset([rec], DatasetOptions(vertical_subset=True, input_size=(64, 64)))[0]
    fed = s["segs"].numpy()[s["line_mask"].numpy()]
    assert L.near_vertical_mask(fed).all()
    assert s["num_hvps"] == 2
    k_inv = np.linalg.inv(camera.intrinsics_normalized(sc.camera.focal_n))
    errors = matched_direction_errors_deg(s["hvps"].numpy().astype(float) @ k_inv.T, sc.horizontal_vps @ k_inv.T)
    assert errors.max() < 3.0


def test_mixed_batch_of_full_and_horizon_only_records(tmp_path):
    """A York-Urban-like record (every target) and an HLW-like one (horizon only) in one batch:
    collate masks the missing targets and the loss averages each term over the samples that
    have it."""
    cam = camera.CameraGeometry.from_degrees(320, 240, 4.0, -2.0, 60.0)
    _draw_scene(tmp_path / "a.png", cam)
    _draw_scene(tmp_path / "b.png", camera.CameraGeometry.from_degrees(320, 240, -6.0, 3.0, 50.0), seed=1)
    full = F.ImageRecord(tmp_path / "a.png", "a", pitch=cam.pitch, roll=cam.roll, vfov=cam.vfov)
    pts = camera.CameraGeometry.from_degrees(320, 240, -6.0, 3.0, 50.0).horizon_px - np.array([160.0, 120.0])
    horizon_only = F.ImageRecord(tmp_path / "b.png", "b", pixel_gt={"horizon_centred_px": pts})
    ds = CalibrationDataset([full, horizon_only], DatasetOptions(input_size=(64, 64), num_lines=32))
    batch = collate([ds[0], ds[1]])
    assert batch["zvp"].shape == (2, 3) and batch["has_zvp"].tolist() == [True, False]
    assert batch["has_hl"].tolist() == [True, True] and batch["has_fovy"].tolist() == [True, False]
    assert torch.all(batch["zvp"][1] == 0) and np.all(batch["vline_labels"][1].numpy() == -1)
    torch.manual_seed(0)  # not whatever the tests before left in the global generator
    model = build_model("official-tiny").eval()
    with torch.no_grad():
        out = model(batch["image"], batch["lines"], batch["line_mask"])
        _, terms = CTRLCCriterion()(out, batch)
        alone = collate([ds[0]])
        _, terms_a = CTRLCCriterion()(model(alone["image"], alone["lines"], alone["line_mask"]), alone)
        only_b = collate([ds[1]])
        _, terms_b = CTRLCCriterion()(model(only_b["image"], only_b["lines"], only_b["line_mask"]), only_b)
    assert all(torch.isfinite(v) for v in terms.values())
    for name in ("loss_zvp", "loss_fovy", "loss_vline_ce", "loss_hline_ce"):  # only the full record counts
        assert float(terms[name]) == pytest.approx(float(terms_a[name]), rel=1e-5), name
    # a batch of two and two batches of one round differently in float32 (~1e-5 of the loss)
    assert float(terms["loss_hl"]) == pytest.approx((float(terms_a["loss_hl"]) + float(terms_b["loss_hl"])) / 2, rel=1e-4)
    assert "loss_zvp" not in terms_b and "loss_hl" in terms_b  # a horizon-only batch has no zenith term


def test_official_list_targets_follow_the_real_image_size(tmp_path):
    """The official lists give focal, pitch and roll, not the image size: the targets come from
    the image's own size (640x480 here), never from an assumed 640x640, and a record moved to
    another size recomputes every target it derived (the issue's case: 55.93 deg vs 43.43 deg)."""
    f, pitch, roll = 320 / np.tan(np.radians(55.93 / 2)), 5.0, -3.0  # 55.93 deg on a 640x640 image
    cv2.imwrite(str(tmp_path / "a.jpg"), np.zeros((480, 640, 3), np.uint8))
    (tmp_path / "l.csv").write_text(f"a.jpg,,0,{pitch},{roll},{f},10,300,600,310\n")
    want_vfov = 2 * np.arctan(240 / f)  # independent: the pinhole FoV of a 480 px tall image
    want_cam = camera.CameraGeometry.from_focal_px(640, 480, np.radians(pitch), np.radians(roll), f)
    (rec,) = F.load_official_list(tmp_path / "l.csv")
    assert (rec.width, rec.height) == (640, 480)
    assert rec.vfov == pytest.approx(want_vfov, abs=1e-12) and np.degrees(rec.vfov) == pytest.approx(43.43, abs=0.05)
    np.testing.assert_allclose(rec.zenith_vp, want_cam.zenith_vp, atol=1e-12)
    # an assumed size first, then the real one: nothing stale survives
    (assumed,) = F.load_official_list(tmp_path / "l.csv", image_size=(640, 640))
    assert np.degrees(assumed.vfov) == pytest.approx(55.93, abs=0.01)
    assumed.with_size(640, 480)
    assert assumed.vfov == pytest.approx(want_vfov, abs=1e-12)
    np.testing.assert_allclose(assumed.zenith_vp, want_cam.zenith_vp, atol=1e-12)
    np.testing.assert_allclose(assumed.horizon, want_cam.horizon, atol=1e-12)
    vps_px = np.array([[10.0, 300.0], [600.0, 310.0]])
    np.testing.assert_allclose(camera.normalized_to_pixels(assumed.horizontal_vps[:, :2] / assumed.horizontal_vps[:, 2:], 640, 480),
                               vps_px, atol=1e-9)
    # the dataset's FoV target is that one, also for a record that still has the assumed size
    _draw_scene(tmp_path / "a.jpg", camera.CameraGeometry(640, 480, np.radians(pitch), np.radians(roll), want_vfov))
    (stale,) = F.load_official_list(tmp_path / "l.csv", image_size=(640, 640))
    sample = CalibrationDataset([stale], DatasetOptions(input_size=(64, 64), num_lines=16))[0]
    assert float(sample["fovy"]) == pytest.approx(want_vfov, abs=1e-6)


def test_a_target_given_for_one_size_is_not_moved_to_another():
    rec = F.ImageRecord(None, "x", zenith_vp=np.array([0.0, -1.0, 0.0]), width=640, height=640)
    rec.with_size(640, 640)  # the same size: fine
    with pytest.raises(ValueError, match="zenith_vp given for 640x640; cannot move to 640x480"):
        rec.with_size(640, 480)


def test_a_target_set_by_hand_after_with_size_is_given_not_derived(tmp_path):
    (tmp_path / "l.csv").write_text("a.jpg,,0,5,-3,600,10,300,600,310\n")
    (rec,) = F.load_official_list(tmp_path / "l.csv", image_size=(640, 640))
    rec.zenith_vp = np.array([0.0, -1.0, 0.0])  # e.g. an estimate put in by hand
    with pytest.raises(F.DatasetFormatError, match="zenith_vp given for 640x640"):
        rec.with_size(640, 480)
