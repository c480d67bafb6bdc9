"""The attention inspector: its .rrd read back against the model's shapes and ``Calibrator.inspect``,
and heat maps of hand-made attention land on the right pixels."""

from __future__ import annotations

import numpy as np
import pytest
import rerun as rr
import torch

from apps import attention_inspector
from ctrlc_core.calibrate import Calibrator
from ctrlc_core.data.synthetic import render_scene
from ctrlc_core.model.ctrlc import CTRLC
from ctrlc_core.preprocess import PreprocessOptions
from ctrlc_viz import rerun_attention, rerun_sinks
from rrd import entities, logged_at, read_rows, static, times


@pytest.fixture(scope="module")
def tiny_checkpoint(official_fixture_dir, tmp_path_factory):
    """The official tiny fixture's weights as an official-format checkpoint file."""
    with np.load(official_fixture_dir / "ctrlc_official_tiny.npz") as z:
        state = {k[6:]: torch.from_numpy(z[k].astype(np.float32) if z[k].dtype == np.float16 else z[k])
                 for k in z.files if k.startswith("state/")}
    path = tmp_path_factory.mktemp("ckpt") / "official_tiny.pth"
    torch.save({"model": state}, path)
    return path


def _tiny_model(seed=0):
    torch.manual_seed(seed)
    return CTRLC("official-tiny").eval()


def test_inspector_with_an_official_checkpoint(tiny_checkpoint, tmp_path, capsys):
    rc = attention_inspector.main(["--checkpoint", str(tiny_checkpoint), "--config", "official-tiny", "--save", str(tmp_path / "a.rrd")])
    assert rc == 0
    rows = read_rows(tmp_path / "a.rrd")
    assert times(rows, "layer") == {0, 1}  # official-tiny: 2 decoder layers
    assert {"/image", "/image/attention/zenith/mean", "/image/attention/fov/head_3", "/image/attention/horizon/head_0",
            "/image/attention/lines/rank_0", "/image/self_attention/zenith", "/image/scores/vertical", "/image/horizon/pred",
            "/image/horizon/gt", "/image/zenith/pred", "/attention/cross", "/metrics/horizon_error", "/text"} <= entities(rows)
    # the attention tensor has the model's shape: (heads, queries, h, w) = (4, 3, 16, 16) for 512x512 inputs
    model, _ = attention_inspector.load_model(tiny_checkpoint, "official-tiny")
    for layer in (0, 1):
        t = logged_at(rows, "/attention/cross", "Tensor:data", "layer", layer)[0]
        assert list(t["shape"]) == [model.config.nheads, 3, 16, 16]
        assert [n for n in t["names"]] == ["head", "query", "y", "x"]
    text = logged_at(rows, "/text", "TextDocument:text", "layer", 0)[0]
    # the image's title first, then the layer's section (its legend first), the checkpoint and the input last
    assert text.startswith("# demo scene\n\n## Decoder layer 0 of 0–1\n\n- colours: ")
    assert text.index("## Decoder layer") < text.index("### Input") < text.index(f"checkpoint: `{tiny_checkpoint}`")
    from ctrlc_core.calibrate import ClassicalCalibrator
    from ctrlc_core.data.demo_scene import load_demo_scene

    alone = ClassicalCalibrator().calibrate(load_demo_scene().image)  # what auto answers on the demo scene
    assert (f"ctrlc calibrate (auto, the default) answers this image with the classical estimator "
            f"({alone.status}, confidence {alone.confidence:.2f})") in text
    # the layer predictions are Calibrator.inspect's
    from ctrlc_core.data import records as inputs

    frame = inputs.demo_frame()
    ins = Calibrator(model, options=PreprocessOptions(num_lines=model.config.max_lines)).inspect(frame.image)
    for layer in (0, 1):
        strip = np.array(logged_at(rows, "/image/horizon/pred", "LineStrips2D:strips", "layer", layer)[0])
        np.testing.assert_allclose(strip, ins.layer_calibrations[layer].horizon_px, atol=1e-2)
    np.testing.assert_allclose(np.array(logged_at(rows, "/attention/cross", "Tensor:data", "layer", 1)[0]["buffer"]).reshape(4, 3, 16, 16),
                               ins.attention["dec_cross"][1, :, :3], atol=1e-6)
    assert "UNTRAINED" not in capsys.readouterr().out


def test_untrained_the_text_says_so(tmp_path, capsys):
    rc = attention_inspector.main(["--untrained", "--config", "official-tiny", "--save", str(tmp_path / "u.rrd")])
    assert rc == 0
    rows = read_rows(tmp_path / "u.rrd")
    text = logged_at(rows, "/text", "TextDocument:text", "layer", 1)[0]
    assert text.splitlines()[0].startswith("**UNTRAINED network")
    assert "UNTRAINED" in capsys.readouterr().out


def _log_and_read(ins, image, path):
    rec = rerun_sinks.new_recording("test")
    rec.save(str(path))
    rerun_attention.log_inspection(ins, image, top_k=2)
    rr.disconnect()
    return read_rows(path)


@pytest.mark.parametrize("size,keep_aspect,cell", [((640, 480), False, (40.0, 30.0)), ((640, 320), True, (40.0, 40.0))])
def test_a_hand_made_hot_patch_lights_that_patch(tmp_path, size, keep_aspect, cell):
    """One hot grid cell in the cross-attention: its heat map pixel is the only opaque one, and
    the logged scale puts it on the image pixels the cell covers (computed here from the input
    geometry: 512 px input, 16 cells, the image squashed or, with keep_aspect, scaled into the
    top-left of the input)."""
    w, h = size
    image = render_scene(seed=1, width=w, height=h).image
    cal = Calibrator(_tiny_model(), options=PreprocessOptions(num_lines=64, keep_aspect=keep_aspect))
    ins = cal.inspect(image)
    assert ins.grid.shape == (16, 16)
    layer, head, query, (i, j) = 1, 2, 0, (5, 11)
    hot = np.zeros_like(ins.attention["dec_cross"])
    hot[layer, head, query, i, j] = 1.0
    ins.attention["dec_cross"] = hot
    rows = _log_and_read(ins, image, tmp_path / "hot.rrd")
    path = "/image/attention/zenith/head_2"
    scale = logged_at(rows, "/image/attention", "Transform3D:scale", "layer", 0)  # above every heat map
    np.testing.assert_allclose(scale[0][:2], cell)
    fmt = logged_at(rows, path, "Image:format", "layer", layer)[0]
    buf = np.array(logged_at(rows, path, "Image:buffer", "layer", layer)[0], np.uint8).reshape(fmt["height"], fmt["width"], 4)
    visible_rows = int(np.ceil(h / cell[1]))
    assert buf.shape[:2] == (min(16, visible_rows), 16)
    alpha = buf[..., 3]
    assert alpha[i, j] == alpha.max() > 0 and (np.delete(alpha.ravel(), i * 16 + j) == 0).all()
    # cell (i, j) covers these image pixels
    x0, y0 = j * cell[0], i * cell[1]
    assert (x0, y0) == (11 * cell[0], 5 * cell[1]) and x0 + cell[0] <= w and y0 + cell[1] <= h
    # the head mean of the same query is lit there too; another head and query are not
    mean = np.array(logged_at(rows, "/image/attention/zenith/mean", "Image:buffer", "layer", layer)[0], np.uint8).reshape(buf.shape)
    assert mean[i, j, 3] == mean[..., 3].max() > 0
    other = np.array(logged_at(rows, "/image/attention/fov/head_2", "Image:buffer", "layer", layer)[0], np.uint8).reshape(buf.shape)
    assert other[..., 3].max() == 0


def test_self_attention_colours_follow_the_query_to_line_weights(tmp_path):
    image = render_scene(seed=2, width=320, height=240).image
    ins = Calibrator(_tiny_model(), options=PreprocessOptions(num_lines=64)).inspect(image)
    slots = rerun_attention.distinct_slots(ins)
    target = slots[3]
    att = np.zeros_like(ins.attention["dec_self"])
    att[:, :, 0, 3 + target] = 1.0  # the zenith query listens to one line token only
    ins.attention["dec_self"] = att
    rows = _log_and_read(ins, image, tmp_path / "self.rrd")
    colours = np.array(logged_at(rows, "/image/self_attention/zenith", "LineStrips2D:colors", "layer", 0))
    assert len(colours) == len(slots)
    values, counts = np.unique(colours, return_counts=True)
    hot = np.flatnonzero(colours != values[np.argmax(counts)])
    assert hot.tolist() == [3]


@pytest.mark.parametrize("argv,message", [
    (["missing.jpg"], "image not found"),
    (["--checkpoint", "nothing.pth"], "checkpoint not found"),
    (["--untrained", "--config", "official-tiny", "--line-slots", "1,x"], "--line-slots"),
    (["--untrained", "--config", "official-tiny", "--line-slots", "5000"], "outside"),
    (["--untrained", "--config", "official-tiny", "--input-size", "huge"], "--input-size"),
    (["--untrained", "--checkpoint", "x.pth"], "exclude each other"),
])
def test_bad_input_is_one_line_exit_2(tmp_path, capsys, argv, message):
    out = tmp_path / "keep.rrd"
    out.write_bytes(b"earlier")
    assert attention_inspector.main(argv + ["--save", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
    assert out.read_bytes() == b"earlier"


def test_a_skipped_image_exits_2_and_the_good_one_is_still_written(tmp_path, capsys):
    import cv2

    good, bad = tmp_path / "good.png", tmp_path / "bad.jpg"
    cv2.imwrite(str(good), cv2.cvtColor(render_scene(seed=1, width=160, height=120).image, cv2.COLOR_RGB2BGR))
    bad.write_bytes(b"not an image")
    out = tmp_path / "two.rrd"
    rc = attention_inspector.main([str(good), str(bad), "--untrained", "--config", "official-tiny", "--save", str(out)])
    assert rc == 2
    err = capsys.readouterr().err
    assert f"skipped: {bad}" in err and "1 of 2 images skipped" in err and "Traceback" not in err
    rows = read_rows(out)
    assert times(rows, "layer") == {0, 1}  # image 0's two decoder layers (frame stride 100): the good one
    assert "## Decoder layer 1 of 0–1 (the output) (image 0: timeline layer #1)" in logged_at(rows, "/text", "TextDocument:text", "layer", 1)[0]
    assert "/image/attention/zenith/mean" in entities(rows)


def test_save_into_a_missing_folder_creates_it_and_says_so(tmp_path, capsys):
    out = tmp_path / "new" / "sub" / "u.rrd"
    assert attention_inspector.main(["--untrained", "--config", "official-tiny", "--save", str(out)]) == 0
    assert out.stat().st_size > 0
    err = capsys.readouterr().err
    assert f"created folder {tmp_path / 'new'} for --save\n" in err


def test_text_panel_lists_the_strongest_cells_with_their_pixels():
    from ctrlc_viz.rerun_attention import cell_lines

    m = np.full((2, 4, 6), 0.01)
    m[0, 2, 5], m[0, 1, 0] = 0.9, 0.5
    m[1, 3, 1] = 0.7
    zen, hor = cell_lines(["zenith", "horizon"], m, (20.0, 10.0), top=2)
    assert zen.startswith("- zenith: scale 0.0100 (black) to 0.9000 (yellow)")
    assert "(2, 5) 0.9000 [x 100–120, y 20–30 px], (1, 0) 0.5000 [x 0–20, y 10–20 px]" in zen
    assert "(3, 1) 0.7000 [x 20–40, y 30–40 px]" in hor


def test_batched_arrow_rows_equal_reruns_own_conversion():
    """The tensor rows and image buffers the inspector builds at once (one send per entity) are,
    row for row, what Rerun's own converters build one row at a time."""
    import pyarrow as pa
    from rerun import encodings

    from ctrlc_viz import rerun_log as RL

    rng = np.random.default_rng(0)
    values = rng.random((3, 2, 3, 4, 5)).astype(np.float32)
    names = ["head", "query", "y", "x"]
    own = pa.concat_arrays([encodings.TensorDataBatch(encodings.TensorData(array=v, dim_names=names)).pa_array for v in values])
    ours = RL.tensor_rows(values, names)
    ours.validate(full=True)
    assert ours.equals(own)
    maps = rng.integers(0, 256, (4, 4 * 5 * 4), dtype=np.uint8)
    buffers = RL._list_rows(maps, rr.components.ImageBufferBatch._ARROW_DATATYPE)
    assert buffers.equals(rr.components.ImageBufferBatch(maps).pa_array)
    # the arrays differ when the content does: the comparison can fail
    assert not RL.tensor_rows(values[::-1], names).equals(own)


def test_heat_maps_sent_at_once_equal_one_log_per_map(tmp_path):
    """``send_heat_maps`` (one Arrow conversion for every entity, sliced per entity) records what
    one ``rr.log`` of ``log_heat_map`` per entity and tick records."""
    from ctrlc_viz import rerun_log as RL

    values = np.random.default_rng(1).random((3, 4, 5, 6)).astype(np.float32)  # (paths, ticks, h, w)
    paths = [f"image/attention/p{i}" for i in range(3)]
    ticks = RL.Ticks("layer", (0, 1, 2, 3))

    def record(name, log):
        rec = rr.RecordingStream("heat", recording_id=name)
        rec.save(str(tmp_path / f"{name}.rrd"))
        with rec:
            log()
        rec.flush()
        rr.disconnect(rec)
        return read_rows(tmp_path / f"{name}.rrd")

    def one_by_one():
        for i, path in enumerate(paths):
            for t, tick in enumerate(ticks.values):
                rr.set_time("layer", sequence=tick)
                RL.log_heat_map(path, values[i, t])

    batched, reference = record("batched", lambda: RL.send_heat_maps(paths, values, ticks)), record("reference", one_by_one)
    fields = ("Image:buffer", "Image:format", "Image:draw_order", "Image:opacity")
    for path in paths:
        for tick in ticks.values:
            got = [logged_at(batched, f"/{path}", f, "layer", tick) for f in fields]
            assert got[0] is not None
            assert got == [logged_at(reference, f"/{path}", f, "layer", tick) for f in fields]
    # a different map at one entity and tick is seen
    values[1, 2, 0, 0] += 5.0
    changed = record("changed", lambda: RL.send_heat_maps(paths, values, ticks))
    assert logged_at(changed, f"/{paths[1]}", "Image:buffer", "layer", 2) != logged_at(reference, f"/{paths[1]}", "Image:buffer", "layer", 2)


def test_one_dark_rim_under_the_coloured_segments_of_every_segment_view(tmp_path):
    """The five segment views (query -> lines, line scores) share one outline entity: the same
    strips as their segments, dark and wider, logged once per image, and in each of those views."""
    from ctrlc_viz import blueprints
    from ctrlc_viz import rerun_log as RL
    from ctrlc_viz import rerun_paths as P

    out = tmp_path / "o.rrd"
    assert attention_inspector.main(["--untrained", "--config", "official-tiny", "--save", str(out)]) == 0
    rows = read_rows(out)
    rims = [r for r in rows if r.entity == f"/{P.TOKEN_OUTLINE}" and r.data.get("LineStrips2D:strips")]
    assert len(rims) == 1
    segments = [r for r in rows if r.entity == "/image/scores/vertical" and r.data.get("LineStrips2D:strips")]
    assert rims[0].data["LineStrips2D:strips"] == segments[0].data["LineStrips2D:strips"]
    assert rims[0].data["LineStrips2D:radii"][0] > segments[0].data["LineStrips2D:radii"][0]
    assert rims[0].data["LineStrips2D:colors"] == [int.from_bytes(bytes([*RL.OUTLINE, 255]), "big")]
    assert {r.entity for r in rows if "outline" in r.entity} == {f"/{P.TOKEN_OUTLINE}"}  # no per-view copies

    def views(c):
        if hasattr(c, "origin"):
            yield c
        else:
            for x in c.contents:
                yield from views(x)

    bp = blueprints.attention_inspector_blueprint(640, 480, ["zenith", "fov", "horizon"], 4, 3)
    segment_views = [v for v in views(bp.root_container) if any(P.SELF_ATTENTION in c or P.SCORES in c for c in v.contents)]
    assert len(segment_views) == 5
    assert all(f"+ {P.TOKEN_OUTLINE}/**" in v.contents for v in segment_views)


def test_many_images_the_text_gives_the_timeline_number_of_each_layer(tmp_path):
    import cv2

    paths = []
    for seed in (1, 2):
        paths.append(tmp_path / f"s{seed}.png")
        cv2.imwrite(str(paths[-1]), cv2.cvtColor(render_scene(seed=seed, width=160, height=120).image, cv2.COLOR_RGB2BGR))
    out = tmp_path / "two.rrd"
    assert attention_inspector.main([*map(str, paths), "--untrained", "--config", "official-tiny", "--save", str(out)]) == 0
    rows = read_rows(out)
    assert times(rows, "layer") == {0, 1, 100, 101}
    text = logged_at(rows, "/text", "TextDocument:text", "layer", 100)[0]
    assert "## Decoder layer 0 of 0–1 (image 1: timeline layer #100)" in text


def test_the_colour_bar_under_the_image_is_the_heat_maps_scale(tmp_path):
    """``image/colour_scale``: a low-to-high ramp through OpenCV's inferno (the heat maps' colours),
    placed under the image, its ends labelled; every error series has its own colour."""
    import cv2

    from ctrlc_viz import colors
    from ctrlc_viz import rerun_paths as P

    out = tmp_path / "bar.rrd"
    assert attention_inspector.main(["--untrained", "--config", "official-tiny", "--save", str(out)]) == 0
    rows = read_rows(out)
    bar = [r for r in rows if r.entity == f"/{P.COLOUR_SCALE}" and r.data.get("Image:buffer")][0]
    fmt = bar.data["Image:format"][0]
    rgba = np.array(bar.data["Image:buffer"][0], np.uint8).reshape(fmt["height"], fmt["width"], 4)
    ramp = (np.linspace(0, 1, fmt["width"]) * 255 + 0.5).astype(np.uint8)
    inferno = cv2.applyColorMap(ramp.reshape(-1, 1), cv2.COLORMAP_INFERNO)[:, 0, ::-1]
    assert fmt["height"] == 2 and fmt["width"] == 64
    np.testing.assert_array_equal(rgba[0, :, :3], inferno)
    np.testing.assert_array_equal(rgba[1], rgba[0])
    w, h = 640, 480  # the demo scene
    t = [r for r in rows if r.entity == f"/{P.COLOUR_SCALE}" and r.data.get("Transform3D:translation")][0].data
    assert t["Transform3D:translation"][0][1] > h  # below the image
    labels = [r for r in rows if r.entity == f"/{P.COLOUR_SCALE_LABELS}" and r.data.get("Points2D:labels")][0].data
    assert labels["Points2D:labels"] == ["low", "high"]
    # beside the bar's ends, not over them: "low" left of its start, "high" right of its end
    x0, scale_x = t["Transform3D:translation"][0][0], t["Transform3D:scale"][0][0]
    (lx, _), (hx, _) = labels["Points2D:positions"]
    assert lx < x0 - 0.03 * w and hx > x0 + scale_x * fmt["width"] + 0.03 * w
    series = {r.entity: r.data["SeriesLines:colors"][0] for r in rows if r.entity.startswith("/metrics/") and r.data.get("SeriesLines:colors")}
    assert len(set(series.values())) == len(series) == len(colors.ERROR_SERIES)
