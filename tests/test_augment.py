"""Training-image augmentation (``ctrlc_core/data/augment.py``): each op keeps the image's size and
geometry, the distortion follows its stated model, draws are reproducible, and training samples
change while their targets do not."""

from __future__ import annotations

import numpy as np
import pytest

from ctrlc_core.data.augment import OPS, Augmentation, radial_distortion
from ctrlc_core.data.synthetic import render_scene


@pytest.fixture(scope="module")
def image():
    return render_scene(3, 320, 240).image


@pytest.mark.parametrize("k1", [-0.05, 0.05])  # the model both ways (training draws k1 >= 0 only)
def test_radial_distortion_moves_a_dot_where_the_model_says(k1):
    h, w = 241, 321
    cx, cy, half = (w - 1) / 2, (h - 1) / 2, 0.5 * np.hypot(w, h)
    for xu, yu in ((40.0, 30.0), (290.0, 200.0), (160.0, 40.0)):
        img = np.zeros((h, w, 3), np.uint8)
        img[int(yu) - 1:int(yu) + 2, int(xu) - 1:int(xu) + 2] = 255
        out = radial_distortion(img, k1).astype(float).sum(axis=2)
        ys, xs = np.nonzero(out > 0.25 * out.max())
        found = np.array([np.average(xs, weights=out[ys, xs]), np.average(ys, weights=out[ys, xs])])
        r2 = ((xu - cx) ** 2 + (yu - cy) ** 2) / half ** 2  # the forward model x_d = x_u (1 + k1 r_u^2)
        expected = np.array([cx + (xu - cx) * (1 + k1 * r2), cy + (yu - cy) * (1 + k1 * r2)])
        assert np.abs(found - expected).max() < 0.75


def test_every_op_keeps_the_size_and_no_op_is_the_identity(image):
    for op in OPS:
        out = Augmentation((op,), 1.0)(image, np.random.default_rng(0))
        assert out.shape == image.shape and out.dtype == np.uint8
        assert not np.array_equal(out, image), op
    assert np.array_equal(Augmentation(OPS, 0.0)(image, np.random.default_rng(0)), image)
    assert np.array_equal(Augmentation((), 1.0)(image, np.random.default_rng(0)), image)
    assert np.array_equal(radial_distortion(image, 0.0), image)


def test_training_draws_only_inward_distortion(monkeypatch):
    """k1 >= 0 (r_u <= r_d): every output pixel samples inside the frame, no reflected border."""
    from ctrlc_core.data import augment

    drawn = []
    monkeypatch.setattr(augment, "radial_distortion", lambda im, k1: drawn.append(k1) or im)
    op = Augmentation(("distortion",), 1.0)
    for seed in range(50):
        op(np.zeros((16, 16, 3), np.uint8), np.random.default_rng(seed))
    assert len(drawn) == 50 and min(drawn) >= 0.0 and max(drawn) <= 0.06 and max(drawn) > 0.03


def test_draws_are_reproducible_and_geometric_ops_can_be_skipped(image):
    aug = Augmentation.parse("all", 1.0)
    a, b = aug(image, np.random.default_rng(5)), aug(image, np.random.default_rng(5))
    assert np.array_equal(a, b) and not np.array_equal(a, aug(image, np.random.default_rng(6)))
    only_distortion = Augmentation(("distortion",), 1.0)
    assert np.array_equal(only_distortion(image, np.random.default_rng(1), geometric=False), image)


def test_parse():
    assert Augmentation.parse("all").ops == OPS
    assert Augmentation.parse("none").ops == () and Augmentation.parse("").ops == ()
    assert Augmentation.parse("noise, blur").ops == ("blur", "noise")  # in the order they run
    with pytest.raises(ValueError, match="unknown augmentation 'sharpen'"):
        Augmentation.parse("blur,sharpen")
    from ctrlc_core.train.config import RECIPES, TrainError, validate

    import dataclasses

    with pytest.raises(TrainError, match="augment"):
        validate(dataclasses.replace(RECIPES["cpu-small"], augment="sharpen"))


def test_training_samples_change_and_their_targets_do_not():
    from ctrlc_core.data.dataset import DatasetOptions
    from ctrlc_core.data.sources import MixedDataset, SourceOptions, SyntheticSource

    source = SyntheticSource(SourceOptions(synthetic_size=(320, 240)))
    options = DatasetOptions(input_size=(128, 128), num_lines=64)
    plain = MixedDataset([source], [1.0], 4, options, seed=0)
    augmented = MixedDataset([source], [1.0], 4, options, seed=0, augment=Augmentation(("color", "noise", "blur"), 1.0))
    for i in range(2):
        a, b = plain[(0, i)], augmented[(0, i)]
        assert a["sample_id"] == b["sample_id"]
        assert not np.array_equal(a["image"].numpy(), b["image"].numpy())
        for key in ("zvp", "hl", "fovy"):
            assert np.array_equal(np.asarray(a[key]), np.asarray(b[key])), key
