"""The inference API: preprocessing, the rewritten fast network, Calibration fields, batching,
checkpoints, bad images and the classical route."""

from __future__ import annotations

import copy
import json
import math

import cv2
import numpy as np
import pytest
import torch

from ctrlc_core import calibrate as C
from ctrlc_core import imageio as IO
from ctrlc_core import preprocess as P
from ctrlc_core.model import checkpoint as CK
from ctrlc_core import lines as L
from ctrlc_core.data.demo_scene import load_demo_scene
from ctrlc_core.fastpath import FusedResNetBody, prepare_for_inference
from ctrlc_core.model import CTRLC, get_config
from ctrlc_core.model.backbone import FrozenBatchNorm2d

from conftest import requires_bf16

REQUIRED = ("image", "width", "height", "pitch_deg", "roll_deg", "vfov_deg", "focal_px", "horizon_px",
            "zenith_vp_px", "method", "checkpoint")


def _randomize_bn(model: CTRLC, seed: int = 0) -> CTRLC:
    """Non-trivial frozen batch-norm statistics, so folding them is really tested."""
    g = torch.Generator().manual_seed(seed)
    for m in model.modules():
        if isinstance(m, FrozenBatchNorm2d):
            n = m.weight.numel()
            m.weight.copy_(0.5 + torch.rand(n, generator=g))
            m.bias.copy_(0.2 * torch.randn(n, generator=g))
            m.running_mean.copy_(0.2 * torch.randn(n, generator=g))
            m.running_var.copy_(0.5 + torch.rand(n, generator=g))
    return model


@pytest.fixture(scope="module")
def tiny_model():
    torch.manual_seed(0)
    return _randomize_bn(CTRLC(get_config("official-tiny")).eval())


@pytest.fixture(scope="module")
def calibrator(tiny_model):
    return C.Calibrator(tiny_model)


@pytest.fixture(scope="module")
def scene():
    return load_demo_scene()


def _inputs(b=2, n=40, h=96, w=128, seed=0):
    g = torch.Generator().manual_seed(seed)
    lines = torch.nn.functional.normalize(torch.randn(b, n, 3, generator=g), dim=-1)
    mask = torch.ones(b, n, dtype=torch.bool)
    mask[1, n // 2:] = False
    return torch.randn(b, 3, h, w, generator=g), lines, mask


# --- the rewritten network -------------------------------------------------------------------


@pytest.mark.parametrize("channels_last,padded", [(False, True), (True, True), (True, False)])
def test_fp32_fast_network_equals_original(tiny_model, channels_last, padded):
    fast = prepare_for_inference(tiny_model, "fp32", channels_last=channels_last)
    assert isinstance(fast.backbone[0].body, FusedResNetBody) == channels_last
    assert not any(isinstance(m, FrozenBatchNorm2d) for m in fast.modules())
    assert any(isinstance(m, FrozenBatchNorm2d) for m in tiny_model.modules())  # original untouched
    x, lines, mask = _inputs()
    if not padded:  # no padding: the attention runs without a mask
        mask[:] = True
    with torch.inference_mode():
        ref = tiny_model(x, lines, mask, return_layers=False)
        out = fast(x, lines, mask, return_layers=False)
    for k in ("zvp", "fovy", "hl", "vline_logits", "hline_logits"):
        a, b = getattr(ref, k), getattr(out, k)
        assert b.dtype == torch.float32
        assert torch.allclose(a, b, atol=2e-5, rtol=1e-4), (k, (a - b).abs().max().item())
    # another input size, then the first again: weights prepacked per shape stay right
    x2 = torch.randn(1, 3, 64, 64, generator=torch.Generator().manual_seed(5))
    with torch.inference_mode():
        assert torch.allclose(tiny_model(x2, lines[:1]).zvp, fast(x2, lines[:1]).zvp, atol=2e-5)
        assert torch.allclose(fast(x, lines, mask).hl, ref.hl, atol=2e-5)


def test_fp32_fast_network_of_a_three_stage_backbone_equals_original():
    """backbone_layers=3 (no layer4): the fused body runs its three stages and agrees."""
    torch.manual_seed(0)
    model = _randomize_bn(CTRLC(get_config("official-tiny", backbone_layers=3)).eval())
    fast = prepare_for_inference(model, "fp32", channels_last=True)
    assert isinstance(fast.backbone[0].body, FusedResNetBody)
    x, lines, mask = _inputs()
    with torch.inference_mode():
        ref, out = model(x, lines, mask, return_layers=False), fast(x, lines, mask, return_layers=False)
    for k in ("zvp", "fovy", "hl", "vline_logits", "hline_logits"):
        a, b = getattr(ref, k), getattr(out, k)
        assert torch.allclose(a, b, atol=2e-5, rtol=1e-4), (k, (a - b).abs().max().item())


@requires_bf16
def test_bf16_fast_network_outputs_float32_and_stays_close(tiny_model):
    fast = prepare_for_inference(tiny_model, "bf16")
    assert fast.backbone[0].body.body.conv1.weight.dtype == torch.bfloat16
    assert fast.zvp_embed.weight.dtype == torch.float32  # heads stay float32
    x, lines, mask = _inputs()
    with torch.inference_mode():
        ref = tiny_model(x, lines, mask, return_layers=False)
        feats_ref = tiny_model.backbone(x)[0]
        with torch.autocast("cpu", dtype=torch.bfloat16):
            out = fast(x, lines, mask, return_layers=False)
            feats = fast.backbone(x.contiguous(memory_format=torch.channels_last))[0]
    assert out.zvp.dtype == torch.float32 and out.hl.dtype == torch.float32
    for k in ("zvp", "fovy", "hl"):
        assert torch.isfinite(getattr(out, k)).all()
    rel = ((feats.float() - feats_ref).norm() / feats_ref.norm()).item()
    assert rel < 0.03, rel  # bfloat16 has 8 significant bits; the features are 1-2 % off
    cos = (out.zvp * ref.zvp).sum(-1).abs()
    assert (cos > 0.99).all()


def test_prepacked_convolution_weights_are_reused_per_input_shape(tiny_model):
    fast = prepare_for_inference(tiny_model, "fp32")
    body = fast.backbone[0].body
    n_convs = sum(isinstance(m, torch.nn.Conv2d) for m in body.body.modules())
    x, lines, mask = _inputs()
    with torch.inference_mode():
        fast(x, lines, mask)
        (key,) = body._packed
        first = dict(body._packed[key])
        assert len(first) == n_convs  # one packed weight per convolution, not per its input shape
        fast(x, lines, mask)
        assert all(body._packed[key][k] is w for k, w in first.items())  # reused, not re-packed
        for size in (64, 80, 112, 128):  # more input shapes than max_shapes: the cache is bounded
            fast(torch.randn(1, 3, size, size), lines[:1])
    assert len(body._packed) <= body.max_shapes


@requires_bf16
def test_bf16_network_keeps_projections_float32_and_products_bfloat16(tiny_model):
    from ctrlc_core.fastpath import Bf16FFNDecoderLayer, Bf16FFNEncoderLayer, Bf16ProductAttention

    fast = prepare_for_inference(tiny_model, "bf16")
    dec, enc = fast.transformer.decoder.layers[0], fast.transformer.encoder.layers[0]
    assert isinstance(dec, Bf16FFNDecoderLayer) and isinstance(enc, Bf16FFNEncoderLayer)
    assert dec.linear1.weight.dtype == torch.bfloat16
    for attn in (dec.self_attn, dec.multihead_attn, enc.self_attn):
        assert isinstance(attn, Bf16ProductAttention)
        assert attn.in_proj_weight.dtype == torch.float32 and attn.out_proj.weight.dtype == torch.float32
    assert fast.input_line_proj.weight.dtype == torch.float32


@requires_bf16
def test_bf16_product_attention_matches_float32_and_respects_padding():
    from ctrlc_core.fastpath import Bf16ProductAttention
    from ctrlc_core.model.transformer import MultiheadAttention

    torch.manual_seed(0)
    ref = MultiheadAttention(32, 4).eval()
    fast = copy.deepcopy(ref)
    fast.__class__ = Bf16ProductAttention
    q, kv = torch.randn(2, 7, 32), torch.randn(2, 11, 32)
    pad = torch.zeros(2, 11, dtype=torch.bool)
    pad[1, 6:] = True
    with torch.inference_mode():
        a = ref(q, kv, kv, pad)[0]
        b = fast(q, kv, kv, pad)[0]
        assert b.dtype == torch.float32
        assert (a - b).abs().max() < 0.02 * a.abs().max()
        kv2 = kv.clone()
        kv2[1, 6:] = 100.0  # padded keys and values must not matter
        assert torch.equal(fast(q, kv2, kv2, pad)[0], b)
        self_out = fast(q, q, q)[0]  # self-attention, no mask
        assert (self_out - ref(q, q, q)[0]).abs().max() < 0.02 * self_out.abs().max()
        # attention maps come from the float32 explicit path
        assert torch.allclose(fast(q, kv, kv, pad, need_weights=True)[1], ref(q, kv, kv, pad, need_weights=True)[1])


@requires_bf16
def test_mixed_precision_keeps_the_transformer_float32_and_is_closer_than_bf16(tiny_model):
    from ctrlc_core.fastpath import Float32Transformer

    mixed = prepare_for_inference(tiny_model, "mixed")
    bf16 = prepare_for_inference(tiny_model, "bf16")
    assert isinstance(mixed.transformer, Float32Transformer)
    assert mixed.backbone[0].body.body.conv1.weight.dtype == torch.bfloat16
    assert mixed.transformer.decoder.layers[0].linear1.weight.dtype == torch.float32
    assert bf16.transformer.decoder.layers[0].linear1.weight.dtype == torch.bfloat16
    x, lines, mask = _inputs()
    with torch.inference_mode():
        ref = tiny_model(x, lines, mask, return_layers=False)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            out_m = mixed(x, lines, mask, return_layers=False)
            out_b = bf16(x, lines, mask, return_layers=False)
    err = lambda o: float((o.hl - ref.hl).abs().max() + (o.zvp - ref.zvp).abs().max())
    assert out_m.hl.dtype == torch.float32 and err(out_m) < err(out_b)
    cal = C.Calibrator(tiny_model, precision="mixed")
    assert cal.precision == "mixed"


def test_prepare_rejects_bad_precision(tiny_model):
    with pytest.raises(ValueError, match="precision"):
        prepare_for_inference(tiny_model, "fp16")
    with pytest.raises(ValueError, match="precision"):
        C.Calibrator(tiny_model, precision="int8")


# --- preprocessing ---------------------------------------------------------------------------


def test_network_pixels_match_official_transform(scene):
    rgb = scene.image
    pix, pad = P.network_input(rgb, (512, 512))
    assert pix.shape == (3, 512, 512) and pix.dtype == np.float32 and not pad.any()
    expect = (cv2.resize(rgb, (512, 512)).astype(np.float32) / 255.0 - P.IMAGENET_MEAN) / P.IMAGENET_STD
    np.testing.assert_allclose(pix, expect.transpose(2, 0, 1), atol=1e-6)


def test_training_and_inference_preprocess_alike(scene, tmp_path):
    """The dataset and the calibrator share one preprocessing path: same pixels, same segments,
    and the same line slots for the same random stream."""
    from ctrlc_core.data.dataset import CalibrationDataset, DatasetOptions
    from ctrlc_core.data.formats import ImageRecord

    path = tmp_path / "scene.png"
    cv2.imwrite(str(path), scene.image[:, :, ::-1])
    rec = ImageRecord(path, "scene.png", pitch=scene.camera.pitch, roll=scene.camera.roll, vfov=scene.camera.vfov)
    sample = CalibrationDataset([rec], DatasetOptions(), seed=5)[0]
    prepared = P.preprocess(str(path), P.PreprocessOptions(), rng=np.random.default_rng([5, 0]))
    np.testing.assert_array_equal(sample["image"].numpy(), prepared.pixels)
    np.testing.assert_array_equal(sample["lines"].numpy(), prepared.lines)
    np.testing.assert_array_equal(sample["org_segs_px"], prepared.sampled_segments_px)


def test_preprocess_lines_are_normalized_with_original_size_and_seeded(scene):
    rgb = scene.image
    h, w = rgb.shape[:2]
    p = P.preprocess(rgb)
    assert (p.width, p.height) == (w, h)
    assert p.lines.shape == (512, 3) and p.mask.shape == (512,) and p.lines.dtype == np.float32
    assert p.mask.sum() == min(512, len(p.segments_px))
    assert np.all(L.segment_lengths(p.segments_px) > 10.0)
    np.testing.assert_allclose(np.linalg.norm(p.lines[p.mask], axis=1), 1.0, atol=1e-5)
    # each valid slot is the normalized line of its segment
    segs_n = L.normalize_segments(p.segments_px[p.index[p.mask]], w, h)
    expect = L.segments_to_lines(segs_n)
    np.testing.assert_allclose(p.lines[p.mask], expect, atol=1e-6)
    again = P.preprocess(rgb)
    np.testing.assert_array_equal(p.index, again.index)
    other = P.preprocess(rgb, P.PreprocessOptions(seed=1))
    if len(p.segments_px) > 512:
        assert not np.array_equal(p.index, other.index)


# --- Calibration -----------------------------------------------------------------------------


def _check_fields(cal: C.Calibration, w: int, h: int):
    assert (cal.width, cal.height) == (w, h)
    for name in ("pitch_deg", "roll_deg", "vfov_deg", "focal_px"):
        assert math.isfinite(getattr(cal, name)), name
    assert -90 <= cal.pitch_deg <= 90 and -180 <= cal.roll_deg <= 180
    assert 0 < cal.vfov_deg < 180 and cal.focal_px > 0
    assert cal.focal_px == pytest.approx(h / (2 * math.tan(math.radians(cal.vfov_deg) / 2)), rel=1e-9)
    for v in (cal.up, cal.zenith_vp, cal.horizon):
        assert v.shape == (3,) and abs(np.linalg.norm(v) - 1) < 1e-9
    assert cal.horizon_px.shape == (2, 2)
    assert cal.horizon_px[0, 0] == 0 and cal.horizon_px[1, 0] == w
    assert np.all(np.isfinite(cal.horizon_px))
    # independent oracles, the convention written out here (not camera.py): normalized = (px - centre) * s
    # with s = 2 / min(W, H); focal f = (H / 2) / tan(vfov / 2) * s; up ∝ (v_x / f, v_y / f, v_z), pointing
    # up in the image (up_y < 0); pitch = atan2(up_z, |up_xy|) (positive looks up), roll = atan2(-up_x, -up_y)
    s = 2.0 / min(w, h)
    f = (h / 2.0) / math.tan(math.radians(cal.vfov_deg) / 2.0) * s
    v = cal.zenith_vp
    up = np.array([v[0] / f, v[1] / f, v[2]])
    up = -up if up[1] > 0 else up
    assert math.degrees(math.atan2(up[2], math.hypot(up[0], up[1]))) == pytest.approx(cal.pitch_deg, abs=1e-7)
    assert math.degrees(math.atan2(-up[0], -up[1])) == pytest.approx(cal.roll_deg, abs=1e-7)
    # the horizon pixels lie on the horizon line a x + b y + c = 0 (normalized), at x = 0 and x = W
    a, b, c = cal.horizon
    for x_px, y_px in cal.horizon_px:
        x_n = (x_px - w / 2.0) * s
        assert y_px == pytest.approx(-(a * x_n + c) / b / s + h / 2.0, abs=1e-6)
    if cal.zenith_vp_px is not None:
        np.testing.assert_allclose(cal.zenith_vp_px, np.asarray(v[:2]) / v[2] / s + np.array([w / 2.0, h / 2.0]), atol=1e-6)
    n = len(cal.segments_px)
    assert cal.segments_px.shape == (n, 4)
    for arr in (cal.vline_scores, cal.hline_scores, cal.vline_labels, cal.hline_labels):
        assert arr.shape == (n,)
    assert np.all((cal.vline_scores >= 0) & (cal.vline_scores <= 1))
    d = cal.to_json_dict()
    for k in REQUIRED:
        assert k in d, k
    json.dumps(d, allow_nan=False)


def test_calibrator_fields_in_range(calibrator, scene):
    h, w = scene.image.shape[:2]
    cal = calibrator.calibrate(scene.image)
    assert cal.method == "network" and cal.precision == "fp32" and cal.checkpoint is None
    _check_fields(cal, w, h)
    assert len(cal.segments_px) == len(np.unique(cal.segments_px, axis=0))  # each segment once
    assert cal.extras["num_line_slots"] == min(512, cal.extras["num_segments_detected"])


def test_batch_equals_singles(calibrator, scene):
    rgb = scene.image
    images = [rgb, cv2.resize(rgb, (400, 300)), np.ascontiguousarray(rgb[40:440, 100:600])]
    batch = calibrator.calibrate_batch(images)
    singles = [calibrator.calibrate(im) for im in images]
    for b, s in zip(batch, singles):
        assert (b.width, b.height) == (s.width, s.height)
        for name in ("pitch_deg", "roll_deg", "vfov_deg"):
            assert getattr(b, name) == pytest.approx(getattr(s, name), abs=1e-3)
        np.testing.assert_allclose(b.horizon_px, s.horizon_px, atol=1e-2)
        np.testing.assert_allclose(b.vline_scores, s.vline_scores, atol=1e-4)
    assert calibrator.calibrate_batch([]) == []


@requires_bf16
@pytest.mark.parametrize("precision", ["bf16", "mixed"])
def test_fast_precisions_batch_equals_singles_with_padded_lines(tiny_model, scene, precision):
    sparse = np.full_like(scene.image, 128)  # 4 line slots used: the batch pads the other 508
    cv2.line(sparse, (100, 50), (120, 400), (255, 255, 255), 3)
    cv2.line(sparse, (300, 200), (600, 220), (0, 0, 0), 3)
    cal = C.Calibrator(tiny_model, precision=precision)
    prepared = [cal.prepare(scene.image), cal.prepare(sparse)]
    assert prepared[1].mask.sum() < prepared[0].mask.sum() == len(prepared[0].mask)
    batch = cal.calibrate_prepared(prepared)
    for b, p in zip(batch, prepared):
        s = cal.calibrate_prepared([p])[0]
        assert b.pitch_deg == pytest.approx(s.pitch_deg, abs=1e-3) and b.roll_deg == pytest.approx(s.roll_deg, abs=1e-3)
        np.testing.assert_allclose(b.horizon_px, s.horizon_px, atol=1e-2)


@requires_bf16
def test_bf16_calibrator_runs(tiny_model, scene):
    cal = C.Calibrator(tiny_model, precision="bf16").calibrate(scene.image)
    assert cal.precision == "bf16"
    _check_fields(cal, scene.image.shape[1], scene.image.shape[0])


def test_array_inputs_of_any_type(calibrator, scene):
    gray = cv2.cvtColor(scene.image, cv2.COLOR_RGB2GRAY)
    for im in (gray, scene.image.astype(np.float32) / 255.0, np.dstack([scene.image, np.full(gray.shape, 255, np.uint8)])):
        _check_fields(calibrator.calibrate(im), gray.shape[1], gray.shape[0])
    with pytest.raises(IO.ImageError, match="shape"):
        calibrator.calibrate(np.zeros((4, 4, 4, 4), np.uint8))


# --- images ----------------------------------------------------------------------------------


def test_bad_image_files_raise_one_line_errors(tmp_path, scene):
    good = tmp_path / "good.jpg"
    cv2.imwrite(str(good), scene.image[:, :, ::-1])
    data = good.read_bytes()
    (tmp_path / "trunc.jpg").write_bytes(data[: len(data) // 2])
    cv2.imwrite(str(tmp_path / "good.png"), scene.image[:, :, ::-1])
    png = (tmp_path / "good.png").read_bytes()
    (tmp_path / "trunc.png").write_bytes(png[: len(png) // 2])
    (tmp_path / "text.jpg").write_text("not an image\n")
    (tmp_path / "empty.png").write_bytes(b"")
    cv2.imwrite(str(tmp_path / "tiny.png"), np.zeros((8, 8, 3), np.uint8))
    cases = {"missing.jpg": "not found", "trunc.jpg": "truncated", "trunc.png": "truncated",
             "text.jpg": "not a readable image", "empty.png": "empty", "tiny.png": "too small"}
    for name, words in cases.items():
        with pytest.raises(IO.ImageError) as info:
            IO.load_image(tmp_path / name)
        msg = str(info.value)
        assert words in msg and "\n" not in msg and name in msg
    loaded = IO.load_image(good)
    assert loaded.rgb.shape == scene.image.shape and (loaded.width, loaded.height) == (640, 480)
    # JPEG data after the end-of-image marker is fine (some cameras append data)
    (tmp_path / "trailing.jpg").write_bytes(data + b"EXTRA")
    assert IO.load_image(tmp_path / "trailing.jpg").width == 640


def test_exif_orientation_is_applied_like_imread(tmp_path):
    from PIL import Image

    im = Image.fromarray(np.random.default_rng(0).integers(0, 255, (300, 400, 3), dtype=np.uint8))
    exif = Image.Exif()
    exif[0x0112] = 6  # rotate 90 degrees
    im.save(tmp_path / "rot.jpg", exif=exif.tobytes())
    loaded = IO.load_image(tmp_path / "rot.jpg")
    assert loaded.rgb.shape[:2] == cv2.imread(str(tmp_path / "rot.jpg")).shape[:2] == (400, 300)
    assert (loaded.width, loaded.height) == (300, 400)


def test_huge_image_uses_a_small_working_copy(tmp_path):
    h, w = 9000, 12000
    im = np.full((h, w), 120, np.uint8)
    cv2.rectangle(im, (3000, 2000), (9000, 7000), 255, -1)  # a bright box: long straight edges
    ok, buf = cv2.imencode(".jpg", im, [cv2.IMWRITE_JPEG_QUALITY, 70])
    assert ok
    path = tmp_path / "huge.jpg"
    buf.tofile(str(path))
    del im, buf
    loaded = IO.load_image(path)
    assert (loaded.width, loaded.height) == (w, h)
    assert max(loaded.rgb.shape[:2]) <= IO.MAX_SIDE_PX
    segs = P.detect_segments(loaded)
    assert len(segs) > 0
    assert segs[:, [0, 2]].max() > 8000  # in ORIGINAL pixels
    p = P.preprocess(loaded)
    assert (p.width, p.height) == (w, h) and p.pixels.shape == (3, 512, 512)


@pytest.mark.parametrize("orientation", [1, 6])
def test_large_png_working_copy_matches_opencv_decode(tmp_path, orientation):
    from PIL import Image

    yy, xx = np.mgrid[0:200, 0:300]
    img = np.stack([xx * 0.8, yy * 1.2, 255 - xx * 0.5], -1).astype(np.uint8)
    cv2.rectangle(img, (60, 40), (220, 150), (250, 250, 250), -1)
    pil = Image.fromarray(img)
    exif = pil.getexif()
    exif[0x0112] = orientation
    path = tmp_path / "big.png"
    pil.save(path, exif=exif.tobytes())
    loaded = IO.load_image(path, max_side=64)  # long side 300 > 2 x 64: the reduced decode
    full = cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)  # OpenCV: EXIF applied
    assert (loaded.height, loaded.width) == full.shape[:2]
    ref = cv2.resize(full, (loaded.rgb.shape[1], loaded.rgb.shape[0]), interpolation=cv2.INTER_AREA)
    assert np.abs(loaded.rgb.astype(int) - ref.astype(int)).mean() < 6.0


# --- checkpoints -----------------------------------------------------------------------------


def test_checkpoint_roundtrip_and_official_layout(tmp_path, tiny_model, scene):
    ours = tmp_path / "ours.pt"
    CK.save_checkpoint(tiny_model, ours)
    cal = C.Calibrator.from_checkpoint(ours).calibrate(scene.image)
    ref = C.Calibrator(tiny_model).calibrate(scene.image)
    assert cal.checkpoint == str(ours)
    assert cal.pitch_deg == pytest.approx(ref.pitch_deg, abs=1e-6)
    # official layout: {"model": state_dict, ...} without our config -> the config must be named
    official = tmp_path / "official.pth"
    torch.save({"model": tiny_model.state_dict(), "epoch": 3}, official)
    cal2 = C.Calibrator.from_checkpoint(official, config="official-tiny").calibrate(scene.image)
    assert cal2.pitch_deg == pytest.approx(ref.pitch_deg, abs=1e-6)


def test_own_checkpoint_in_paper_structure_tensor_order_reloads(tmp_path):
    torch.manual_seed(0)
    model = CTRLC(get_config("official-tiny", structure_tensor_order="paper")).eval()
    path = tmp_path / "paper_order.pt"
    CK.save_checkpoint(model, path)
    loaded, name = CK.load_model(path)
    assert name == "checkpoint config" and loaded.config.structure_tensor_order == "paper"
    assert torch.equal(loaded.input_line_proj.weight, model.input_line_proj.weight)
    official = tmp_path / "official.pth"  # official-style weights still need the official order
    torch.save({"model": model.state_dict()}, official)
    with pytest.raises(C.CheckpointLoadError, match="official"):
        CK.load_model(official, get_config("official-tiny", structure_tensor_order="paper"))


def test_checkpoint_error_names_the_keys_on_one_line(tmp_path, tiny_model):
    state = tiny_model.state_dict()
    keys = list(state)
    broken = {k: v for k, v in state.items() if k not in keys[:7]}
    broken["extra.weight"] = torch.zeros(1)
    path = tmp_path / "broken.pth"
    torch.save({"model": broken}, path)
    with pytest.raises(C.CheckpointLoadError) as info:
        CK.load_model(path, "official-tiny")
    msg = str(info.value)
    assert "\n" not in msg and "7 missing key(s)" in msg and "(2 more)" in msg
    assert all(k in msg for k in keys[:5]) and "extra.weight" in msg
    assert all(k in info.value.detail for k in keys[:7])  # the full list


def test_wrong_architecture_checkpoint_is_a_clear_error(tmp_path, tiny_model):
    path = tmp_path / "tiny.pt"
    CK.save_checkpoint(tiny_model, path)
    with pytest.raises(C.CheckpointLoadError) as info:
        C.Calibrator.from_checkpoint(path, config="cpu-small")
    msg = str(info.value)
    assert "does not match" in msg and "\n" not in msg and "cpu-small" in msg
    official = tmp_path / "official.pth"
    torch.save({"model": tiny_model.state_dict()}, official)
    with pytest.raises(C.CheckpointLoadError, match="paper"):  # default architecture: paper
        CK.load_model(official)
    garbage = tmp_path / "garbage.pt"
    garbage.write_text("definitely not a checkpoint")
    with pytest.raises(C.CheckpointLoadError, match="not a readable"):
        CK.load_model(garbage)
    with pytest.raises(C.CheckpointLoadError, match="not found"):
        CK.load_model(tmp_path / "nope.pt")


# --- classical route -------------------------------------------------------------------------


def test_classical_route(scene):
    h, w = scene.image.shape[:2]
    cal = C.classical_calibrate(scene.image, seed=0)
    assert cal.method == "classical" and cal.checkpoint is None and cal.precision is None
    _check_fields(cal, w, h)
    assert cal.vline_labels.sum() > 0
    # the demo scene has exact ground truth; the classical estimator should be near it
    assert cal.pitch_deg == pytest.approx(math.degrees(scene.camera.pitch), abs=3.0)
    assert cal.roll_deg == pytest.approx(math.degrees(scene.camera.roll), abs=3.0)


@pytest.mark.parametrize("batch_size", [1, 3])
def test_calibrate_paths_keeps_input_order_and_carries_on(calibrator, scene, tmp_path, batch_size):
    good = tmp_path / "good.png"
    cv2.imwrite(str(good), scene.image[:, :, ::-1])
    (tmp_path / "text.jpg").write_text("not an image")
    inputs = [str(good), str(tmp_path / "missing.jpg"), (str(tmp_path / "glob*"), "glob*: no files match"),
              str(tmp_path / "text.jpg"), str(good)]
    results = list(C.calibrate_paths(inputs, calibrator, batch_size=batch_size))
    assert [r.path for r in results] == [str(good), str(tmp_path / "missing.jpg"), str(tmp_path / "glob*"),
                                         str(tmp_path / "text.jpg"), str(good)]
    assert [r.ok for r in results] == [True, False, False, False, True]
    assert "file not found" in results[1].error and results[2].error == "glob*: no files match"
    direct = calibrator.calibrate(str(good))
    for r in (results[0], results[4]):
        assert r.calibration.image == str(good) and r.image.width == scene.image.shape[1]
        assert r.calibration.pitch_deg == pytest.approx(direct.pitch_deg, abs=1e-4)  # batched: float rounding
    classical = list(C.calibrate_paths([str(good), str(tmp_path / "text.jpg")], C.ClassicalCalibrator()))
    assert classical[0].calibration.method == "classical" and not classical[1].ok
    assert classical[0].calibration.pitch_deg == pytest.approx(C.classical_calibrate(str(good)).pitch_deg)
