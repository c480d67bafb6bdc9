"""The label stepper: its .rrd read back and compared with the core's trace, computed here."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from apps import label_stepper
from ctrlc_core import labels as LB
from ctrlc_core import lines as L
from ctrlc_core.data.demo_scene import load_demo_scene
from ctrlc_viz import colors
from rrd import entities, latest_at, logged_at, read_rows, rgba, static, times

SEG = "/image/segments"


def _trace_like_training(image, zenith_vp, horizon, focal_n, seed=0):
    """What training labels the image with, from the core's primitives: the dataset's LSD
    segments (all of them), its generator default_rng([seed, 0]) after the 512-slot sample, the
    trace with the image's focal."""
    from ctrlc_core.data.dataset import DatasetOptions
    from ctrlc_core.imageio import as_loaded_image
    from ctrlc_core.preprocess import detect_segments, preprocess

    opt = DatasetOptions()
    loaded = as_loaded_image(image, opt.max_side)
    rng = np.random.default_rng([seed, 0])
    p = preprocess(loaded, opt, rng=rng, segments_px=detect_segments(loaded, opt))
    segs = L.normalize_segments(p.segments_px, loaded.width, loaded.height)
    return segs, LB.trace_labels(L.segments_to_lines(segs), L.segment_lengths(segs), zenith_vp, horizon, seed=rng,
                                 focal_n=focal_n)


def _pixels(points_n, w, h):
    """Normalized -> pixel coordinates by the convention written out: x_px = x_n min(W, H) / 2 + W / 2."""
    return np.asarray(points_n) * (min(w, h) / 2.0) + np.array([w / 2.0, h / 2.0])


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("stepper")
    rc = label_stepper.main(["--save", str(out / "demo.rrd"), "--png", str(out / "demo.png")])
    assert rc == 0
    return out, read_rows(out / "demo.rrd")


def test_demo_recording_has_every_stage_and_entity(demo_run):
    _, rows = demo_run
    assert times(rows, "stage") == set(range(1, 10))
    assert {"/image", SEG, "/image/lines", "/image/candidates", "/image/vps/vp1", "/image/vps/vp2", "/image/vps/true",
            "/image/horizon/gt", "/image/zenith/gt", "/text", "/sphere/grid", "/sphere/candidates", "/sphere/vps/vp1",
            "/sphere/horizon"} <= entities(rows)
    assert "/image/horizon/estimate" not in entities(rows)
    # the image is JPEG and decodes to the scene's size
    blob = logged_at(rows, "/image", "EncodedImage:blob", "stage", 1)[0]
    assert logged_at(rows, "/image", "EncodedImage:media_type", "stage", 1) == ["image/jpeg"]
    decoded = cv2.imdecode(np.frombuffer(bytes(blob), np.uint8), cv2.IMREAD_COLOR)
    assert decoded.shape == (480, 640, 3)
    # the line classes are named in the annotation context
    ctx = static(rows, "/image", "AnnotationContext:context")
    names = {c["class_description"]["info"]["label"] for c in ctx[0]}
    assert {"vertical (zenith VP)", "horizontal", "neither", "ignored (between δ0 and δ1)"} <= names


def test_stages_show_the_cores_trace(demo_run):
    out, rows = demo_run
    scene = load_demo_scene()
    w, h = scene.camera.width, scene.camera.height
    segs, tr = _trace_like_training(scene.image, scene.camera.zenith_vp, scene.camera.horizon, scene.camera.focal_n)
    want = _pixels(segs.reshape(-1, 2, 2), w, h)
    for stage in range(1, 10):  # one batched LineStrips2D at every stage, with the trace's segments
        strips = latest_at(rows, SEG, "LineStrips2D:strips", "stage", stage)
        assert strips is not None and len(strips) == len(tr.lines)
        np.testing.assert_allclose(np.array(strips), want, atol=1e-2)
        assert len(logged_at(rows, SEG, "LineStrips2D:colors", "stage", stage)) == len(tr.lines)  # this stage's colours
    # stage 3: every valid candidate; stage 4: the near-horizon ones in their own colour
    assert len(logged_at(rows, "/image/candidates", "Points2D:positions", "stage", 3)) == tr.candidate_valid.sum()
    c4 = rgba(logged_at(rows, "/image/candidates", "Points2D:colors", "stage", 4))
    assert (c4[:, :3] != colors.REJECTED).any(axis=1).sum() == tr.near_horizon.sum()
    # stage 5: marker size grows with the support m_i
    r5 = np.array(logged_at(rows, "/image/candidates", "Points2D:radii", "stage", 5))
    sup = tr.support[tr.candidate_valid]
    near = tr.near_horizon[tr.candidate_valid]
    assert np.argmax(r5) in np.flatnonzero(sup == sup.max()) and r5[near].min() >= r5[~near].max()
    # stage 6: the first VP's inliers; stage 8: the second's
    c6 = rgba(logged_at(rows, SEG, "LineStrips2D:colors", "stage", 6))[:, :3]
    assert (c6 == colors.HORIZONTAL_1).all(axis=1).sum() == tr.first_inliers.sum()
    c8 = rgba(logged_at(rows, SEG, "LineStrips2D:colors", "stage", 8))[:, :3]
    assert (c8 == colors.HORIZONTAL_2).all(axis=1).sum() == tr.second_inliers.sum()
    c7 = rgba(logged_at(rows, SEG, "LineStrips2D:colors", "stage", 7))[:, :3]
    assert (c7 == colors.REJECTED).all(axis=1).sum() == tr.removed.sum()
    # the VPs where the trace put them, with their coordinates in the label: inside the view exactly,
    # beyond it on the ray from the image centre towards them, at the view's border, marked off view
    from ctrlc_viz.rerun_log import LABEL_MARGIN_KEPT, VIEW_MARGIN

    m = VIEW_MARGIN * LABEL_MARGIN_KEPT  # labelled points stay this far into the margin, their labels inside the view
    x0, y0, x1, y1 = -m * w, -m * h, (1 + m) * w, (1 + m) * h
    for path, vp, stage in (("/image/vps/vp1", tr.first_vp, 6), ("/image/vps/vp2", tr.second_vp, 8)):
        pos = np.array(logged_at(rows, path, "Points2D:positions", "stage", stage))[0]
        true = _pixels(vp[:2] / vp[2], w, h)
        label = logged_at(rows, path, "Points2D:labels", "stage", stage)[0]  # short; the position is in the text
        assert label.startswith(path.rsplit("/", 1)[-1].upper())
        assert f"at ({true[0]:.0f}, {true[1]:.0f}) px" in logged_at(rows, "/text", "TextDocument:text", "stage", stage)[0]
        if x0 <= true[0] <= x1 and y0 <= true[1] <= y1:
            np.testing.assert_allclose(pos, true, atol=1e-2)
        else:
            centre = np.array([w / 2, h / 2])
            along = (pos - centre) @ (true - centre) / np.linalg.norm(true - centre) ** 2
            assert 0 < along < 1 and np.linalg.norm(centre + along * (true - centre) - pos) < 1e-2  # on the ray
            assert x0 - 1 <= pos[0] <= x1 + 1 and y0 - 1 <= pos[1] <= y1 + 1 and "off view" in label
    # stage 9: the labels as class ids
    ids = np.array(logged_at(rows, SEG, "LineStrips2D:class_ids", "stage", 9))
    assert (ids == colors.VERTICAL_ID).sum() == (tr.zenith_labels == 1).sum()
    assert (ids == colors.HORIZONTAL_1_ID).sum() == ((tr.horizontal_labels == 1) & tr.first_inliers & (tr.zenith_labels != 1)).sum()
    text = logged_at(rows, "/text", "TextDocument:text", "stage", 9)[0]
    assert f"status: **{tr.status}**" in text and "ground truth" in text
    assert f"**{int(tr.near_horizon.sum())}** candidates" in logged_at(rows, "/text", "TextDocument:text", "stage", 4)[0]
    png = cv2.imread(str(out / "demo.png"))
    assert png.shape == (h, w, 3)


def test_far_vps_are_clamped_into_the_view_and_keep_their_coordinates(demo_run):
    _, rows = demo_run
    scene = load_demo_scene()
    w, h = scene.camera.width, scene.camera.height
    z = scene.camera.zenith_vp
    true_px = _pixels(z[:2] / z[2], w, h)  # about 2800 px above the image: outside the fixed bounds
    pos = np.array(logged_at(rows, "/image/zenith/gt", "Points2D:positions", "stage", 1))[0]
    assert -0.5 * h <= pos[1] <= 1.5 * h and -0.5 * w <= pos[0] <= 1.5 * w
    assert logged_at(rows, "/image/zenith/gt", "Points2D:labels", "stage", 1)[0] == "zenith VP (off view)"
    assert (f"zenith VP at ({true_px[0]:.0f}, {true_px[1]:.0f}) px, off view"
            in logged_at(rows, "/text", "TextDocument:text", "stage", 1)[0])  # where it lies, in the text panel
    # on the ray from the image centre towards the VP
    d_true, d_pos = true_px - [w / 2, h / 2], pos - [w / 2, h / 2]
    assert abs(d_true[0] * d_pos[1] - d_true[1] * d_pos[0]) < 1e-3 * np.linalg.norm(d_true) * np.linalg.norm(d_pos)


def test_true_vps_are_labelled_on_the_image_and_unlabelled_on_the_sphere(demo_run):
    """On the sphere a pseudo VP sits on its true VP, where two labels would cover each other:
    the true VPs there are unlabelled, the pseudo VPs keep theirs, the text names the white markers."""
    _, rows = demo_run
    assert logged_at(rows, "/sphere/true_vps", "Points3D:positions", "stage", 6) is not None
    assert logged_at(rows, "/sphere/true_vps", "Points3D:labels", "stage", 6) is None
    assert logged_at(rows, "/sphere/vps/vp1", "Points3D:labels", "stage", 6) == ["VP1"]
    assert logged_at(rows, "/image/vps/true/labels", "Points2D:labels", "stage", 6)[0].startswith("true VP A")
    assert "white markers: the true VPs" in logged_at(rows, "/text", "TextDocument:text", "stage", 6)[0]


def test_dataset_mode_logs_frames_and_vp_errors_against_the_truth(tmp_path):
    from ctrlc_core.data.synthetic import render_scene

    rc = label_stepper.main(["--dataset", "synthetic", "--frames", "2", "--start", "3", "--size", "320x240",
                             "--save", str(tmp_path / "ds.rrd")])
    assert rc == 0
    rows = read_rows(tmp_path / "ds.rrd")
    assert times(rows, "frame") == {0, 1}
    assert times(rows, "stage") == set(range(1, 10)) | set(range(11, 20))
    for f, seed in enumerate((3, 4)):
        sc = render_scene(seed=seed, width=320, height=240)
        _, tr = _trace_like_training(sc.image, sc.zenith_vp, sc.horizon, sc.camera.focal_n)
        k_inv = np.linalg.inv(np.diag([sc.camera.focal_n, sc.camera.focal_n, 1.0]))
        got = [r.data["Scalars:scalars"][0] for r in rows if r.entity == "/metrics/vp1_error_deg" and r.times.get("frame") == f]
        assert len(got) == 1
        # VP1's angle to the nearer true VP, with directions K^-1 v computed here
        d = k_inv @ tr.first_vp
        errs = [np.degrees(np.arccos(min(1.0, abs(d @ (k_inv @ t)) / np.linalg.norm(d) / np.linalg.norm(k_inv @ t)))) for t in sc.horizontal_vps]
        assert got[0] == pytest.approx(min(errs), abs=1e-6)
        assert logged_at(rows, SEG, "LineStrips2D:class_ids", "stage", 10 * f + 9) is not None
        # the text panel gives the stage, and the timeline's number for it
        for stage in (1, 9):
            text = logged_at(rows, "/text", "TextDocument:text", "stage", 10 * f + stage)[0]
            assert f"## Stage {stage}/9: " in text and f"(image {f}: timeline stage #{10 * f + stage})" in text


def test_plain_image_uses_an_estimate_marked_not_ground_truth(tmp_path):
    from ctrlc_core.data.synthetic import render_scene

    cv2.imwrite(str(tmp_path / "street.png"), render_scene(seed=5, width=320, height=240).image[:, :, ::-1])
    rc = label_stepper.main([str(tmp_path / "street.png"), "--save", str(tmp_path / "plain.rrd")])
    assert rc == 0
    rows = read_rows(tmp_path / "plain.rrd")
    assert "/image/horizon/estimate" in entities(rows) and "/image/horizon/gt" not in entities(rows)
    assert "NOT ground truth" in logged_at(rows, "/text", "TextDocument:text", "stage", 1)[0]
    assert "NOT ground truth" in logged_at(rows, "/image/horizon/estimate", "LineStrips2D:labels", "stage", 1)[0]
    from ctrlc_core.model.checkpoint import shipped_checkpoint

    text = logged_at(rows, "/text", "TextDocument:text", "stage", 1)[0]
    assert "by ctrlc calibrate (auto:classical, confidence" in text and "the classical estimator answered" in text
    if shipped_checkpoint() is not None:  # auto's network is the shipped one, and the text says so
        assert "shipped demo network" in text


def test_york_urban_image_with_its_gt(yud_dir, tmp_path):
    from ctrlc_core.data.formats import load_york_urban

    rec = load_york_urban(yud_dir / "gt.csv")[0]
    rc = label_stepper.main([str(rec.image_path), "--gt", str(yud_dir / "gt.csv"), "--save", str(tmp_path / "y.rrd")])
    assert rc == 0
    rows = read_rows(tmp_path / "y.rrd")
    assert "/image/horizon/gt" in entities(rows)
    true = np.array(logged_at(rows, "/image/vps/true/labels", "Points2D:labels", "stage", 6))
    assert sorted(str(t).split(" (")[0] for t in true) == ["true VP A", "true VP B"]  # "(off view)" may follow
    assert len(true) == 2 and len(logged_at(rows, "/image/vps/true", "Points2D:positions", "stage", 6)) == 2
    # where the GT horizon is, from gt.csv by the database's own projection (its README): a direction
    # (X, Y, Z) in its y-up camera frame images at (cx + f X / Z, cy - f Y / Z), so the plane
    # orthogonal to the zenith d images as v = cy + (d_x (u - cx) + d_z f) / d_y
    import csv

    with open(yud_dir / "gt.csv", newline="") as fh:
        row = next(r for r in csv.DictReader(fh) if r["name"] == rec.image_path.stem)
    f, cx, cy = (float(row[k]) for k in ("focal_px", "cx", "cy"))
    dx, dy, dz = (float(row[f"zenith_{k}"]) for k in "xyz")
    strip = latest_at(rows, "/image/horizon/gt", "LineStrips2D:strips", "stage", 9)
    points = np.array(strip).reshape(-1, 2)
    assert len(points) >= 2 and np.ptp(points[:, 0]) > 300  # across the image
    np.testing.assert_allclose(points[:, 1], cy + (dx * (points[:, 0] - cx) + dz * f) / dy, atol=0.5)


@pytest.mark.parametrize("argv,message", [
    (["missing.jpg"], "image not found"),
    (["BAD"], "not a readable image"),
    (["GOOD", "--pitch-deg", "3"], "missing --roll-deg, --vfov-deg"),
    (["GOOD", "--pitch-deg", "0", "--roll-deg", "0", "--vfov-deg", "500"], "--vfov-deg"),
    (["GOOD", "--synthetic", "3"], "choose one input"),
    (["--synthetic", "1", "--size", "big"], "--size"),
    (["--dataset", "nowhere/"], "not found"),
    (["--dataset", "synthetic", "--frames", "0"], "--frames"),
    (["--checkpoint", "nothing.pth"], "checkpoint not found"),
])
def test_bad_input_is_one_line_exit_2_and_keeps_what_was_written(tmp_path, capsys, argv, message):
    (tmp_path / "bad.jpg").write_bytes(b"not an image")
    cv2.imwrite(str(tmp_path / "good.png"), np.full((64, 64, 3), 128, np.uint8))
    old = tmp_path / "old.rrd"
    old.write_bytes(b"an earlier recording")
    argv = [a.replace("BAD", str(tmp_path / "bad.jpg")).replace("GOOD", str(tmp_path / "good.png")) for a in argv]
    assert label_stepper.main(argv + ["--save", str(old)]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
    assert old.read_bytes() == b"an earlier recording"


def test_unwritable_save_path_is_one_line(tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    assert label_stepper.main(["--save", str(tmp_path / "file" / "x.rrd")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "error:" in err


def test_a_skipped_dataset_image_exits_2_and_the_others_are_logged(tmp_path, monkeypatch, capsys):
    from ctrlc_core.data.synthetic import render_scene

    monkeypatch.setenv("CTRLC_SHIPPED_WEIGHTS", "none")  # the classical estimate: quick
    folder = tmp_path / "images"
    folder.mkdir()
    cv2.imwrite(str(folder / "a_good.png"), cv2.cvtColor(render_scene(seed=3, width=160, height=120).image, cv2.COLOR_RGB2BGR))
    (folder / "b_bad.jpg").write_bytes(b"not an image")
    out = tmp_path / "d.rrd"
    assert label_stepper.main(["--dataset", str(folder), "--save", str(out)]) == 2
    err = capsys.readouterr().err
    assert "skipped: " in err and "b_bad.jpg" in err and "1 of 2 images skipped" in err
    rows = read_rows(out)
    assert {r.times.get("frame") for r in rows if "frame" in r.times} == {0}  # the good image
    assert SEG in entities(rows)


def test_save_and_png_into_missing_folders_create_them_and_say_so(tmp_path, capsys):
    save, png = tmp_path / "rec" / "x.rrd", tmp_path / "pics" / "deep" / "x.png"
    assert label_stepper.main(["--synthetic", "3", "--size", "160x120", "--save", str(save), "--png", str(png)]) == 0
    assert save.stat().st_size > 0 and png.stat().st_size > 0
    err = capsys.readouterr().err.splitlines()
    assert f"created folder {tmp_path / 'rec'} for --save" in err
    assert f"created folder {tmp_path / 'pics'} for --png" in err


@pytest.mark.parametrize("seed", [0, 7])
def test_the_stepper_traces_what_training_labels_with(yud_dir, seed):
    """York Urban images as a training source without horizontal VPs (a panorama crop's case):
    the stepper's pseudo VPs and labels are those of the dataset's own sample for that image and
    seed (CalibrationDataset[0]: its segments, its 512-slot sample, its generator, its focal)."""
    import argparse
    import dataclasses

    from ctrlc_core.data import records as inputs
    from ctrlc_core.data.dataset import CalibrationDataset, DatasetOptions
    from ctrlc_core.data.formats import load_york_urban

    args = argparse.Namespace(num_lines=512, num_pairs=LB.DEFAULT_NUM_PAIRS, seed=seed)
    for rec in load_york_urban(yud_dir / "gt.csv")[:3]:
        frame = inputs.gt_frame(rec.image_path, yud_dir / "gt.csv")
        frame.record.horizontal_vps = None  # trace them, as for a source without true VPs
        trace, _ = label_stepper.label(frame, args)
        train_rec = dataclasses.replace(frame.record, image=frame.image, _derived={})
        sample = CalibrationDataset([train_rec], DatasetOptions(), seed=seed)[0]
        k = int(sample["num_hvps"])
        assert k == min(2, len(trace.horizontal_vps))
        np.testing.assert_allclose(sample["hvps"][:k].numpy(), np.asarray(trace.horizontal_vps)[:k], atol=1e-6)
        mask = sample["line_mask"].numpy()
        lines = sample["lines"].numpy().astype(np.float64)[mask]
        want = LB.label_against_any(lines, trace.horizontal_vps)  # the slots' labels from the stepper's VPs
        assert np.array_equal(sample["hline_labels"].numpy()[mask], want)
