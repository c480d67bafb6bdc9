"""The benchmark builder and its command: official CSV lists, splits by panorama, bad files."""

import csv
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from apps import build_benchmark as app
from ctrlc_core import camera
from ctrlc_core.data import benchmark_builder as B
from ctrlc_core.data import splits as SP
from ctrlc_core.data import panorama as P
from ctrlc_core.data.formats import load_official_list, read_line_file


def room_pano(wp=1024, hp=512, seed=0):
    """Equirectangular view from inside a box room whose walls run along the world x and z axes,
    tiled in a checker pattern: straight edges along the three Manhattan axes."""
    rng = np.random.default_rng(seed)
    hi = np.array([rng.uniform(3, 5), 1.5, rng.uniform(3, 5)])  # y down: the floor 1.5 m below
    lo = np.array([-rng.uniform(3, 5), -2.5, -rng.uniform(3, 5)])  # the ceiling 2.5 m above
    rows, cols = np.mgrid[0:hp, 0:wp]
    d = P.equirect_to_directions(cols, rows, wp, hp)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(d > 0, hi / d, lo / d)
    t = np.where(np.isfinite(t) & (t > 0), t, np.inf)
    axis = np.argmin(t, axis=-1)
    p = d * np.take_along_axis(t, axis[..., None], -1)
    cells = np.floor(p / 0.5).astype(int)
    checker = np.zeros((hp, wp), int)
    for a, (i, j) in enumerate([(1, 2), (0, 2), (0, 1)]):
        m = axis == a
        checker[m] = (cells[m, i] + cells[m, j]) % 2
    base = np.array([[190, 170, 140], [90, 110, 150], [205, 205, 210]])[axis]
    return np.clip(base * (0.6 + 0.4 * checker[..., None]), 0, 255).astype(np.uint8)


@pytest.fixture(scope="module")
def pano_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("panos")
    for k in range(3):
        cv2.imwrite(str(d / f"room{k}.jpg"), room_pano(seed=k)[..., ::-1])
    data = (d / "room0.jpg").read_bytes()
    (d / "truncated.jpg").write_bytes(data[: len(data) // 2])
    (d / "noise.png").write_bytes(b"not an image at all")
    cv2.imwrite(str(d / "square.png"), np.zeros((64, 64, 3), np.uint8))
    (d / "notes.txt").write_text("ignored: not an image suffix")
    return d


@pytest.fixture(scope="module")
def built(pano_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    report = B.build_benchmark(pano_dir, out, crops_per_pano=2, size=(128, 128), split=(0.34, 0.33, 0.33),
                               seed=3, write_lines=True)
    return out, report


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.reader(fh))


def test_bad_panoramas_are_reported_and_skipped(built):
    out, report = built
    reasons = {p.split("/")[-1]: r for p, r in report.skipped}
    assert set(reasons) == {"truncated.jpg", "noise.png", "square.png"}
    assert "truncated" in reasons["truncated.jpg"]
    assert "not a readable image" in reasons["noise.png"]
    assert "2:1" in reasons["square.png"] and "64x64" in reasons["square.png"]
    info = json.loads(json.dumps(report.as_dict()))  # JSON-ready
    assert len(info["skipped"]) == 3 and set(info["panoramas"]) == {"room0.jpg", "room1.jpg", "room2.jpg"}


def test_official_csv_format_and_exact_ground_truth(built):
    out, report = built
    assert report.crops == 6 and report.rejected_views == 0
    all_rows = []
    for split in SP.SPLITS:
        rows = _rows(out / f"gsv_{split}.csv")
        assert len(rows) == report.rows[split]
        all_rows += rows
    for row in all_rows:
        assert len(row) == 10
        image = cv2.imread(str(out / row[0]))
        assert image.shape == (128, 128, 3)
        fov, pitch, roll, focal = map(float, row[2:6])
        assert 40 <= fov <= 80 and -30 <= pitch <= 40 and -20 <= roll <= 20
        assert round(fov, 2) == fov and round(pitch, 2) == pitch  # exactly what the image was made with
        assert focal == pytest.approx(128 / (2 * np.tan(np.radians(fov) / 2)), rel=1e-12)
        segs = read_line_file(out / row[1])
        assert len(segs) > 10 and np.all(segs >= -1) and np.all(segs <= 129)
        assert np.all(np.isfinite([float(v) for v in row[6:10]]))
    # the project's loader reads it back as the same camera
    recs = load_official_list(out / "gsv_train.csv", image_size=(128, 128)) if report.rows["train"] else []
    for rec, row in zip(recs, _rows(out / "gsv_train.csv")):
        assert np.degrees(rec.pitch) == pytest.approx(float(row[3])) and np.degrees(rec.vfov) == pytest.approx(float(row[2]))


def test_pseudo_vps_are_the_room_axes(pano_dir):
    """In a box room the true horizontal VPs are the world x and z axes: the pseudo VPs, written
    in pixels, must be near them (pseudo VPs are intersections of line pairs: a few degrees off,
    and now and then a wrong second one), and far from axes turned by 45°."""
    pano = cv2.cvtColor(cv2.imread(str(pano_dir / "room1.jpg")), cv2.COLOR_BGR2RGB)
    rng = np.random.default_rng(0)
    errors, turned = [], []
    c, s = np.cos(np.pi / 4), np.sin(np.pi / 4)
    for _ in range(8):
        fov, pitch, roll, yaw = SP.sample_view(rng, SP.PROTOCOLS["gsv"])
        view, geo = P.perspective_from_equirect(pano, 160, 128, np.radians(fov), np.radians(pitch), np.radians(roll), yaw)
        _, hvps, status = B.pseudo_vps(view, geo, rng)
        if status != "ok":
            continue
        px = B.vps_to_pixels(hvps, 160, 128)
        found = camera.unit(np.concatenate([camera.pixels_to_normalized(px, 160, 128), np.ones((2, 1))], 1))
        dirs = camera.unit(found @ np.linalg.inv(camera.intrinsics_normalized(geo.focal_n)).T)
        r = camera.rotation_world_to_camera(geo.pitch, geo.roll, yaw)
        for axes, out in (([[1.0, 0, 0], [0, 0, 1.0]], errors), ([[c, 0, s], [-s, 0, c]], turned)):
            true_dirs = np.asarray(axes) @ r.T
            out.extend(np.degrees(np.arccos(np.clip(np.abs(dirs @ true_dirs.T).max(axis=1), 0, 1))))
    assert len(errors) >= 8
    assert np.median(errors) < 3.0 and np.mean(np.array(errors) < 4.0) >= 0.75, np.round(errors, 1)
    assert np.median(turned) > 20.0


def test_split_is_by_panorama_and_deterministic(built, pano_dir, tmp_path):
    out, report = built
    split_of = {}
    for split in SP.SPLITS:
        for row in _rows(out / f"gsv_{split}.csv"):
            pano = row[0].split("/")[1]
            assert split_of.setdefault(pano, split) == split  # never two splits for one panorama
    # each panorama's split is the hash split of its name alone (computed here independently)
    assert report.panoramas == SP.hash_splits(sorted(report.panoramas), (0.34, 0.33, 0.33), report.settings["seed"])
    assert {p: s for p, s in split_of.items()} == {Path(n).stem: s for n, s in report.panoramas.items()}
    assert sum(report.rows.values()) == 6
    again = B.build_benchmark(pano_dir, tmp_path / "again", crops_per_pano=2, size=(128, 128), split=(0.34, 0.33, 0.33),
                              seed=3, write_lines=True)
    for split in SP.SPLITS:
        assert _rows(tmp_path / "again" / f"gsv_{split}.csv") == _rows(out / f"gsv_{split}.csv")
    other = B.build_benchmark(pano_dir, tmp_path / "other", crops_per_pano=2, size=(128, 128), seed=4)
    assert sum((_rows(tmp_path / "other" / f"gsv_{s}.csv") for s in SP.SPLITS), []) != sum((_rows(out / f"gsv_{s}.csv") for s in SP.SPLITS), [])
    assert all(row[1] == "" for s in SP.SPLITS for row in _rows(tmp_path / "other" / f"gsv_{s}.csv"))  # no line files asked


def test_param_list_and_sun360(pano_dir, tmp_path):
    plist = tmp_path / "list.csv"
    plist.write_text("a.jpg,a_line.csv,64.0,-8,3,512.1,1,2,3,4\nb.jpg,b_line.csv,72.0,10,-14,440.4,1,2,3,4\n")
    out = tmp_path / "p"
    B.build_benchmark(pano_dir, out, crops_per_pano=2, size=(96, 96), param_list=plist)
    got = {tuple(map(float, r[2:5])) for s in SP.SPLITS for r in _rows(out / f"gsv_{s}.csv")}
    assert got and got <= {(64.0, -8.0, 3.0), (72.0, 10.0, -14.0)}
    rng = np.random.default_rng(0)
    fovs = [SP.sample_view(rng, SP.PROTOCOLS["sun360"])[0] for _ in range(400)]
    assert 80 < max(fovs) <= 90 and min(fovs) >= 40
    assert SP.split_counts(3, (0.8, 0.1, 0.1)) == (3, 0, 0) and sum(SP.split_counts(7, (0.8, 0.1, 0.1))) == 7


def test_command_line(pano_dir, tmp_path, capsys):
    out = tmp_path / "cli"
    rc = app.main([str(pano_dir), str(out), "--crops-per-pano", "1", "--size", "96", "96", "--quiet"])
    printed = capsys.readouterr().out
    assert rc == 2 and "wrote 3 crops from 3 panoramas" in printed and "skipped 3 panoramas" in printed
    assert (out / "gsv_train.csv").exists()
    info = json.loads((out / "build_report.json").read_text())  # the app writes the report file
    assert info["protocol"] == "gsv" and len(info["skipped"]) == 3 and sum(info["rows"].values()) == 3
    for bad in ([str(tmp_path / "missing"), str(out)],
                [str(pano_dir), str(out), "--split", "0.5", "0.5", "0.5"],
                [str(pano_dir), str(out), "--size", "0", "10"],
                [str(pano_dir), str(out), "--protocol", "nyu"],
                [str(pano_dir), str(out), "--param-list", str(tmp_path / "nope.csv")]):
        with pytest.raises(SystemExit) as exc:
            app.main(bad)
        err = capsys.readouterr().err
        assert exc.value.code == 2 and err.count("\n") == 1 and "error" in err, (bad, err)
    broken = tmp_path / "broken.csv"
    broken.write_text("only,three,columns\n")
    assert app.main([str(pano_dir), str(out), "--param-list", str(broken), "--quiet"]) == 2
    assert "expected 10 columns" in capsys.readouterr().err


def test_real_panoramas(panorama_dir, tmp_path):
    """Two of the shared real panoramas, one crop each (skips without the shared data)."""
    picked = tmp_path / "real"
    picked.mkdir()
    for name in sorted(p.name for p in panorama_dir.glob("*.jpg"))[:2]:
        (picked / name).symlink_to(panorama_dir / name)
    report = B.build_benchmark(picked, tmp_path / "out", crops_per_pano=1, size=(128, 128))
    assert not report.skipped and report.crops + report.rejected_views == 2


def test_the_hash_split_moves_only_the_file_added_or_removed():
    names = [f"pano_{i:03d}.jpg" for i in range(60)]
    base = SP.hash_splits(names, (0.8, 0.1, 0.1), seed=0)
    for changed in (["aaa_first.jpg"] + names, names[1:], names[:30] + names[31:] + ["zzz.jpg"]):
        again = SP.hash_splits(changed, (0.8, 0.1, 0.1), seed=0)
        assert all(again[n] == base[n] for n in changed if n in base)  # nobody else moves
    counts = {s: list(base.values()).count(s) for s in SP.SPLITS}
    assert 36 <= counts["train"] <= 56 and counts["val"] >= 1 and counts["test"] >= 1  # the fractions, on average
    assert SP.hash_splits(names, (0.8, 0.1, 0.1), seed=1) != base  # the seed matters


def test_every_split_with_a_share_gets_a_panorama():
    """Pure hashing can leave the 10 % splits of a small folder empty; each one with a share gets
    a panorama whenever there are enough files (counted here, not by the split's own code)."""
    for seed in range(20):
        for n in (3, 5, 10, 20):
            names = [f"p{i}.jpg" for i in range(n)]
            got = SP.hash_splits(names, (0.8, 0.1, 0.1), seed)
            assert sorted(got) == sorted(names) and all(list(got.values()).count(s) >= 1 for s in SP.SPLITS), (seed, n)
    assert set(SP.hash_splits(["a.jpg", "b.jpg"], (0.5, 0.5, 0.0), 0).values()) == {"train", "val"}
