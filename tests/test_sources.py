"""Training data sources (ctrlc_core.data.sources): specs, weighted mixing, panorama splits,
determinism per (seed, epoch, index), rank shares."""

from __future__ import annotations

import dataclasses
import inspect
import shutil

import cv2
import numpy as np
import pytest

from ctrlc_core.data.records import record_from_camera
from ctrlc_core.data import splits as SP
from ctrlc_core.data import sources as S
from ctrlc_core.data.dataset import DatasetOptions
from ctrlc_core.data.panorama import EquirectPanorama
from ctrlc_core.data.synthetic import render_scene

OPT = DatasetOptions(input_size=(64, 64), num_lines=32)


def test_parse_source():
    assert S.parse_source("synthetic") == S.SourceSpec("synthetic", None, 1.0)
    assert S.parse_source("synthetic:0.5") == S.SourceSpec("synthetic", None, 0.5)
    assert S.parse_source("panos:/a/b:2") == S.SourceSpec("panos", "/a/b", 2.0)
    assert S.parse_source("list:C:/x/train.csv") == S.SourceSpec("list", "C:/x/train.csv", 1.0)  # ':' in a path
    for bad in ("folder:/x", "panos", "panos:/x:0", "panos:/x:-1", "synthetic:/x"):
        with pytest.raises(S.SourceError):
            S.parse_source(bad)


@pytest.fixture(scope="module")
def pano_folder(tmp_path_factory):
    """Ten small 2:1 panoramas with different colours, and one file that is not 2:1."""
    d = tmp_path_factory.mktemp("panos")
    rng = np.random.default_rng(0)
    for i in range(10):
        img = rng.integers(0, 255, (64, 128, 3), dtype=np.uint8)
        cv2.line(img, (0, 32), (127, 32), (255, 255, 255), 2)
        cv2.imwrite(str(d / f"p{i}.png"), img)
    cv2.imwrite(str(d / "square.png"), np.zeros((64, 64, 3), np.uint8))
    return d


def test_panoramas_split_by_panorama(pano_folder):
    opt = S.SourceOptions(crop_sizes=((48, 32),), val_fraction=0.2, seed=3)
    src = S.PanoramaSource(pano_folder, opt)
    train = {p.name for p in src.train}
    val = {p.name for p in src.val}
    names = [f"p{i}.png" for i in range(10)]
    assert val == {n for n, s in SP.hash_splits(names, (0.8, 0.2, 0.0), 3).items() if s == "val"}  # by (seed, name)
    assert train == set(names) - val and val and train
    assert [p for p, _ in src.skipped] == [str(pano_folder / "square.png")]
    legacy = S.PanoramaSource(pano_folder, dataclasses.replace(opt, split="shuffle"))  # runs made before the hash split
    assert {p.name for p in legacy.val} == {n for n, s in SP.assign_splits(names, (0.8, 0.2, 0.0), S._seed(3, S._SPLIT)).items()
                                            if s == "val"}
    # training crops only from training panoramas, validation crops only from held-out ones
    assert {src.train_record(e, j).meta["panorama"] for e in range(2) for j in range(16)} == train
    assert {r.meta["panorama"] for r in src.val_records(6)} == val
    # a crop is what its id says: the view of that panorama with those angles, and its exact GT
    rec = src.train_record(1, 5)
    _, name, size, fov, pitch, roll, yaw = rec.name.split(":")
    w, h = (int(v) for v in size.split("x"))
    angles = [np.radians(float(s.split("=")[1])) for s in (fov, pitch, roll, yaw)]
    pano = cv2.cvtColor(cv2.imread(str(pano_folder / name)), cv2.COLOR_BGR2RGB)
    image, geo = EquirectPanorama(pano).view(w, h, *angles)
    assert np.abs(image.astype(int) - rec.image.astype(int)).max() <= 1  # yaw printed to 0.01 deg
    assert np.allclose(rec.zenith_vp, geo.zenith_vp) and np.isclose(rec.vfov, geo.vfov)
    # the split depends on the seed, not on the order of calls
    assert {p.name for p in S.PanoramaSource(pano_folder, opt).val} == val


def test_synthetic_source_ids_reproduce_the_scene():
    src = S.SyntheticSource(S.SourceOptions(synthetic_size=(64, 48), seed=1))
    rec = src.train_record(2, 7)
    seed = int(rec.name.split(":")[1])
    sc = render_scene(seed, 64, 48)
    assert np.array_equal(rec.image, sc.image) and np.allclose(rec.horizontal_vps, sc.horizontal_vps)
    assert np.allclose(rec.zenith_vp, sc.zenith_vp) and np.isclose(rec.vfov, sc.vfov)
    train_ids = {src.train_record(e, j).name for e in range(2) for j in range(6)}
    assert len(train_ids) == 12 and not train_ids & {r.name for r in src.val_records(4)}


def test_mixed_dataset_weights_and_determinism(pano_folder):
    opt = S.SourceOptions(synthetic_size=(64, 48), crop_sizes=((64, 48),), seed=0)
    sources = [S.SyntheticSource(opt), S.PanoramaSource(pano_folder, opt)]
    ds = S.MixedDataset(sources, [1.0, 4.0], 10, OPT, seed=5)
    assert ds.counts() == [2, 8]  # exact shares (largest remainder)
    src, draw = ds.plan(0)
    assert np.bincount(src).tolist() == [2, 8] and sorted(draw[src == 1]) == list(range(8))
    ids = [ds[(0, i)]["sample_id"] for i in range(10)]
    assert sum(i.startswith("pano:") for i in ids) == 8
    again = S.MixedDataset(sources, [1.0, 4.0], 10, OPT, seed=5)
    a, b = ds[(0, 4)], again[(0, 4)]
    assert a["sample_id"] == b["sample_id"] and np.array_equal(a["lines"], b["lines"]) and np.array_equal(a["image"], b["image"])
    assert "org_img" not in a  # training samples ship no full-size image
    assert [ds[(1, i)]["sample_id"] for i in range(10)] != ids  # a new epoch draws new samples


def test_epoch_sampler_shares_and_skip():
    full = list(S.EpochSampler(10, seed=2))
    assert sorted(i for _, i in full) == list(range(10))
    r0, r1 = list(S.EpochSampler(10, 0, 2, seed=2)), list(S.EpochSampler(10, 1, 2, seed=2))
    assert len(r0) == len(r1) == 5 and not {i for _, i in r0} & {i for _, i in r1}
    s = S.EpochSampler(10, seed=2)
    s.set_epoch(3)
    epoch3 = list(s)
    assert {e for e, _ in epoch3} == {3} and [i for _, i in epoch3] != [i for _, i in full]
    s.set_epoch(3, skip=4)
    assert list(s) == epoch3[4:] and len(s) == 6


class _ListLike:
    """A finite source of 4 records, the first unreadable (a missing file), cycled as a list is."""

    finite, name = True, "list:stub"

    def __init__(self, tmp_path):

        scenes = [render_scene(s, 96, 72) for s in range(3)]
        good = [record_from_camera(f"r{i + 1}", sc.camera, image=sc.image) for i, sc in enumerate(scenes)]
        bad = record_from_camera("r0", scenes[0].camera)
        bad.image_path = tmp_path / "missing.png"
        self.records = [bad, *good]

    def train_record(self, epoch, draw):
        return self.records[draw % len(self.records)]


def test_a_list_retry_takes_the_next_record(tmp_path):
    # epoch_size 8 is a multiple of the list's 4 records: draw j + k * epoch_size would be r0 every time
    src = _ListLike(tmp_path)
    ds = S.MixedDataset([src], [1.0], 8, OPT, seed=0)
    src_idx, draw = ds.plan(0)
    index = int(np.flatnonzero(draw % 4 == 0)[0])  # the sample that draws the unreadable r0
    with pytest.warns(UserWarning, match="skipped r0"):
        sample = ds[(0, index)]
    assert sample["sample_id"] == "r1"  # the next record of the list



def test_the_seed_streams_of_the_sources_are_distinct():
    """SeedSequence pads with zeros, so (seed, tag, e) and (seed, tag, e, 0) are ONE stream: the
    crop order of an epoch and its first crop drew from the same numbers. Each stream has its
    own tag now; the streams the sources draw from (the call patterns in sources.py) differ."""
    from ctrlc_core.data import sources as S

    assert np.random.SeedSequence([7, 3, 2]).generate_state(1)[0] == np.random.SeedSequence([7, 3, 2, 0]).generate_state(1)[0]
    seed, seeds = 0, []
    for e in range(3):
        seeds += [S._seed(seed, S._CROP_ORDER, e), S._seed(seed, S._PLAN, e)]
        seeds += [S._seed(seed, S._CROP, e, d) for d in range(3)] + [S._seed(seed, S._SCENE, e, d) for d in range(3)]
        seeds += [S._seed(seed, S._PLAN, e, n) for n in range(1, 4)]  # a list's order: never 0 records
        seeds += [S._seed(seed, tag, e, i, k) for tag in (S._LINES, S._AUGMENT) for i in range(2) for k in range(2)]
        seeds += [S._seed(seed, S._LINE_DROP, e, i) for i in range(2)]
    seeds += [S._seed(seed, S._VAL_CROP, k) for k in range(3)] + [S._seed(seed, S._VAL_SCENE, k) for k in range(3)]
    seeds.append(S._seed(seed, S._SPLIT))
    assert len(set(seeds)) == len(seeds)
    src = inspect.getsource(S)
    assert "_seed(self.options.seed, _CROP, epoch))" not in src  # the old shared stream


def test_the_panorama_cache_is_bounded_by_bytes(pano_folder):
    src = S.PanoramaSource(pano_folder, S.SourceOptions(crop_sizes=((48, 32),), val_fraction=0.2, seed=3))
    one = src._pano(src.train[0]).padded.nbytes
    src.cache_bytes = int(2.5 * one)  # room for two
    for p in src.train[:5]:
        src._pano(p)
    assert list(src._cache) == src.train[3:5] and src.cached_bytes() <= src.cache_bytes
    src._pano(src.train[3])  # a hit moves it to the back: the least recently used goes first
    src._pano(src.train[0])
    assert list(src._cache) == [src.train[3], src.train[0]]
    src.cache_bytes = 1  # smaller than one panorama: the one asked for still stays
    assert src._pano(src.train[1]) is src._cache[src.train[1]] and len(src._cache) == 1
    crop = src.crop(src.train[2], np.random.default_rng(0))  # and crops still come out
    assert crop.image.shape == (32, 48, 3)


def test_adding_or_removing_a_panorama_moves_only_that_one(pano_folder, tmp_path):
    """The issue's case: a file that sorts first, or one removed, must not move the others."""
    opt = S.SourceOptions(crop_sizes=((48, 32),), val_fraction=0.2, seed=3)
    base = S.PanoramaSource(pano_folder, opt)
    split_of = lambda src: {p.name: ("val" if p in src.val else "train") for p in src.train + src.val}  # noqa: E731
    folder = tmp_path / "panos"
    shutil.copytree(pano_folder, folder)
    cv2.imwrite(str(folder / "a_first.png"), np.full((64, 128, 3), 90, np.uint8))
    grown = split_of(S.PanoramaSource(folder, opt))
    (folder / "a_first.png").unlink()
    (folder / "p4.png").unlink()
    shrunk = split_of(S.PanoramaSource(folder, opt))
    before = split_of(base)
    assert all(grown[n] == s for n, s in before.items()) and "a_first.png" in grown
    assert all(shrunk[n] == before[n] for n in shrunk) and "p4.png" not in shrunk
