import cv2
import numpy as np
import pytest

from ctrlc_core import lines as L


def _box_image(h=240, w=320, dtype=np.uint8, channels=3):
    img = np.zeros((h, w, 3), np.uint8)
    cv2.rectangle(img, (60, 50), (260, 190), (255, 255, 255), -1)
    cv2.line(img, (20, 220), (300, 210), (180, 180, 180), 3)
    if channels == 1:
        img = img[..., 0]
    elif channels == 4:
        img = np.concatenate([img, np.full((h, w, 1), 255, np.uint8)], axis=2)
    if dtype == np.uint16:
        img = img.astype(np.uint16) * 257
    elif dtype == np.float32:
        img = img.astype(np.float32) / 255.0
    return img


@pytest.mark.parametrize("dtype,channels", [(np.uint8, 3), (np.uint8, 1), (np.uint8, 4), (np.uint16, 3), (np.float32, 3)])
def test_lsd_accepts_common_image_types(dtype, channels):
    segs = L.detect_segments_px(_box_image(dtype=dtype, channels=channels))
    assert segs.dtype == np.float32 and segs.shape[1] == 4
    assert len(segs) >= 4  # the four box edges at least
    assert np.all(L.segment_lengths(segs) > L.DEFAULT_MIN_LENGTH_PX)
    # the same segments whatever the encoding
    ref = L.detect_segments_px(_box_image())
    assert len(segs) == len(ref)


def test_lsd_finds_the_box_edges_and_scale_maps_back():
    img = _box_image()
    for scale in (1.0, 0.5):
        segs = L.detect_segments_px(img, scale=scale)
        # a long horizontal segment near y = 50 spanning most of the box's top edge
        top = [s for s in segs if abs(s[1] - 50) < 3 and abs(s[3] - 50) < 3 and abs(s[2] - s[0]) > 150]
        assert top, f"top edge not found at scale {scale}"


def test_blank_and_tiny_images_give_empty_arrays():
    for img in (np.zeros((100, 100), np.uint8), np.zeros((1, 1, 3), np.uint8), np.zeros((8, 8, 3), np.uint8)):
        ls = L.extract_lines(img)
        assert len(ls) == 0 and ls.lines.shape == (0, 3) and ls.segments.shape == (0, 4)
        sampled, mask, index = L.sample_segments(ls.segments, 512)
        assert sampled.shape == (512, 4) and not mask.any() and np.all(index == -1)


def test_bad_shapes_raise_clear_errors():
    with pytest.raises(ValueError, match="channels"):
        L.to_gray_u8(np.zeros((4, 4, 2), np.uint8))
    with pytest.raises(ValueError, match="image"):
        L.to_gray_u8(np.zeros((4,), np.uint8))


def test_normalization_and_line_equations():
    segs_px = np.array([[0.0, 240.0, 640.0, 240.0], [320.0, 0.0, 320.0, 480.0], [10, 10, 10, 10]])
    segs = L.normalize_segments(segs_px, 640, 480)
    assert np.allclose(segs[0], [-4 / 3, 0, 4 / 3, 0]) and np.allclose(segs[1], [0, -1, 0, 1])
    lines = L.segments_to_lines(segs)
    assert np.allclose(np.abs(lines[0]), [0, 1, 0])  # y = 0
    assert np.allclose(np.abs(lines[1]), [1, 0, 0])  # x = 0
    assert np.allclose(lines[2], 0)  # zero length -> zero row, no NaN
    # both endpoints lie on their line
    ones = np.ones((3, 1))
    for p in (np.hstack([segs[:, :2], ones]), np.hstack([segs[:, 2:], ones])):
        assert np.allclose(np.sum(p * lines, axis=1), 0)


def test_structure_tensor_orders():
    line = np.array([[2.0, 3.0, 5.0]])
    assert np.allclose(L.structure_tensor(line, "paper"), [[4, 6, 10, 9, 15, 25]])
    assert np.allclose(L.structure_tensor(line, "official"), [[4, 6, 9, 15, 25, 10]])
    import torch

    assert torch.allclose(L.structure_tensor(torch.tensor(line), "official"), torch.tensor([[4.0, 6, 9, 15, 25, 10]], dtype=torch.float64))
    with pytest.raises(ValueError):
        L.structure_tensor(line, "other")


def test_sampling_is_seeded_length_weighted_and_padded():
    rng = np.random.default_rng(1)
    segs = np.zeros((600, 4))
    segs[:, 2] = np.where(np.arange(600) < 300, 10.0, 1.0)  # first half 10x longer
    a = L.sample_segments(segs, 512, seed=3)
    b = L.sample_segments(segs, 512, seed=3)
    c = L.sample_segments(segs, 512, seed=4)
    assert np.array_equal(a[2], b[2]) and not np.array_equal(a[2], c[2])
    assert a[1].all() and a[0].shape == (512, 4)
    frac_long = np.mean(a[2] < 300)
    assert 0.85 < frac_long < 0.96  # expected 10/11
    few = rng.normal(size=(20, 4))
    s, m, i = L.sample_segments(few, 512, seed=0)
    assert m.sum() == 20 and np.allclose(s[:20], few) and np.all(s[20:] == 0) and np.all(i[20:] == -1)


def test_near_vertical_subset():
    segs = np.array([[0, 0, 0, 1.0], [0, 0, 1.0, 0], [0, 0, 0.3, 1.0], [0, 0, 0.5, 1.0]])
    assert L.near_vertical_mask(segs).tolist() == [True, False, True, False]  # 16.7° in, 26.6° out
    assert len(L.near_vertical_segments(segs)) == 2
    assert len(L.near_vertical_segments(segs[1:2])) == 1  # falls back to all, as official


def test_lsd_scale_parameter_changes_detection():
    img = cv2.GaussianBlur(_box_image(), (0, 0), 1.0)
    fine = L.detect_segments_px(img)
    coarse = L.detect_segments_px(img, lsd_scale=0.5)
    assert len(fine) >= 4 and len(coarse) >= 4
    assert not (len(fine) == len(coarse) and np.allclose(fine, coarse))


def test_line_image_crossings_are_the_chord_through_the_image():
    """Against a brute force: walk along each line in fine steps and keep the points inside."""
    w, h = 320, 200
    rng = np.random.default_rng(0)
    segs_px = np.concatenate([rng.uniform(-100, 400, (40, 4)), [[10, 0, 10, 50], [0, 20, 5, 20], [-50, -50, -60, -40]]])
    ls = L.LineSet.from_segments_px(segs_px, w, h)
    got = L.line_image_crossings_px(ls.lines, w, h)
    for seg, chord in zip(segs_px, got):
        p0, d = seg[:2], (seg[2:] - seg[:2]) / np.linalg.norm(seg[2:] - seg[:2])
        t = np.linspace(-2000, 2000, 400001)
        pts = p0 + t[:, None] * d
        inside = pts[(pts[:, 0] >= 0) & (pts[:, 0] <= w) & (pts[:, 1] >= 0) & (pts[:, 1] <= h)]
        if len(inside) < 2:
            assert np.isnan(chord).all()
            continue
        ends = inside[[0, -1]]
        if np.linalg.norm(chord[0] - ends[0]) > np.linalg.norm(chord[0] - ends[1]):
            ends = ends[::-1]
        np.testing.assert_allclose(chord, ends, atol=0.02)
    assert np.isnan(got[-1]).all()  # y = -x - 100 misses the image
