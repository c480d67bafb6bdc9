"""Look inside every CTRL-C decoder layer in Rerun: one tick of the ``layer`` timeline per layer.

    python -m apps.attention_inspector IMAGE... --checkpoint ctrl-c.pth            # ours or official
    python -m apps.attention_inspector IMG.jpg --gt yud_train/gt.csv --checkpoint W # errors per layer
    python -m apps.attention_inspector                 # the demo scene, the shipped demo weights (weights/)
    python -m apps.attention_inspector --untrained     # the demo scene, UNTRAINED network (says so)
    python -m apps.attention_inspector IMG.jpg --serve # web viewer on 127.0.0.1 only

Per layer: each query's (zenith, FoV, horizon) cross-attention over the image grid, per head and
head-averaged, as heat maps on the image and as a Tensor (head, query, y, x); the top-k line
tokens' cross-attention (``--line-slots`` picks them by index); the self-attention from the
queries to the line tokens and the vertical / horizontal line scores as segment colours; the
layer's horizon and zenith against the ground truth, with the errors as scalars. Everything comes
from ``Calibrator.inspect``. Sinks as in Rerun's examples (``--save``, ``--serve``, ``--connect``,
``--stdout``, ``--spawn``); by default an .rrd is saved and the command that opens it printed
(a missing folder of ``--save`` is created, and said so). Bad input: one line on stderr, exit
code 2; so is an image that is skipped (the others are still logged). SIGTERM and SIGHUP stop
it as Ctrl-C does.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import cv2
import torch
from tqdm import tqdm

from ctrlc_core.calibrate import Calibrator, CheckpointLoadError
from ctrlc_core.data import records
from ctrlc_core.imageio import ImageError
from ctrlc_core.model import CTRLC
from ctrlc_core.model.card import backbone_variant
from ctrlc_core.model.checkpoint import load_model, shipped_checkpoint, shipped_note
from ctrlc_core.model.configs import config_names
from ctrlc_core.preprocess import PreprocessOptions
from ctrlc_viz import blueprints, rerun_attention, rerun_sinks
from ctrlc_viz import rerun_paths as P

from . import inputs
from .flags import cli_text
from .signals import run_stoppable

APP_ID = "ctrlc_attention_inspector"
DEFAULT_SAVE = "out/attention_inspector.rrd"
FRAME_STRIDE = 100  # many images: image f's layer l is at layer = 100 f + l
SHIPPED_NOTE = "the shipped demo weights (a small CPU-trained model, far from paper accuracy)"
UNTRAINED = "**UNTRAINED network: random weights (--untrained, or no --checkpoint and no shipped weights).** The maps show the plumbing, not what a trained model attends to."


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description="Per-layer decoder attention of CTRL-C in Rerun.",
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("images", nargs="*", type=Path, help="image files (default: the embedded demo scene)")
    p.add_argument("--checkpoint", type=Path, help="our or an official checkpoint (default: the shipped demo weights, "
                                                  "weights/ctrlc-cpu-small-demo.pth; an untrained network where they are absent)")
    p.add_argument("--untrained", action="store_true", help="random weights (--config, default paper) instead of any checkpoint")
    p.add_argument("--config", choices=config_names(), help="architecture (default: the checkpoint's, else paper)")
    p.add_argument("--gt", type=Path, metavar="FILE", help="ground truth of the images (York Urban gt.csv or any format `ctrlc evaluate` reads)")
    p.add_argument("--top-k", type=int, default=rerun_attention.DEFAULT_TOP_K, help="line tokens shown by score (default 3)")
    p.add_argument("--line-slots", help="comma-separated line slots to show instead of the top-k, e.g. 0,5,17")
    p.add_argument("--input-size", help="network input W x H (default: the checkpoint's, e.g. 512x512 for the official model)")
    p.add_argument("--keep-aspect", action="store_true", help="pad the network input instead of squashing the image")
    p.add_argument("--seed", type=int, default=0, help="line sampling (and the untrained network's weights)")
    p.add_argument("--layer", type=int, default=None, metavar="N",
                   help="open the viewer at decoder layer N (0 = the first; --serve's URL, and the `ctrlc view --at` hint "
                        "of a saved recording; default: the last layer)")
    rerun_sinks.add_sink_args(p)
    return p


def build_network(args) -> tuple[Calibrator, str, str]:
    """The calibrator and what the text panel says of its network: a banner on top (UNTRAINED, or
    the shipped weights' caveat; else "") and the checkpoint line under "Input" ("" untrained):
    ``--checkpoint``, else (unless ``--untrained``) the shipped demo weights, else an untrained network."""
    if args.untrained and args.checkpoint is not None:
        raise ValueError("--untrained and --checkpoint exclude each other")
    checkpoint, shipped = args.checkpoint, False
    if checkpoint is None and not args.untrained:
        checkpoint = shipped_checkpoint()
        shipped = checkpoint is not None
    if checkpoint is not None:
        model, described = load_model(checkpoint, None if shipped else args.config)
        banner = f"*{SHIPPED_NOTE}*" if shipped else ""
        variant = backbone_variant(dataclasses.asdict(model.config))
        network = f"checkpoint: `{checkpoint}` ({described}: {model.config.backbone}{f' with {variant}' if variant else ''}, {model.config.dec_layers} decoder layers)"
        if shipped:
            network += f"; {SHIPPED_NOTE}"
    else:
        torch.manual_seed(args.seed)
        model = CTRLC(args.config or "paper").eval()
        banner, network = UNTRAINED, ""
    size = inputs.parse_size(args.input_size, "--input-size") if args.input_size else tuple(model.config.input_size)
    opts = PreprocessOptions(num_lines=model.config.max_lines, input_size=size, keep_aspect=args.keep_aspect, seed=args.seed)
    return Calibrator(model, options=opts, copy_model=False), banner, network


def parse_slots(text: str | None, num_slots: int) -> list[int] | None:
    if not text:
        return None
    try:
        slots = [int(v) for v in text.split(",")]
    except ValueError:
        raise ValueError(f"--line-slots must be comma-separated integers, got {text!r}") from None
    bad = [s for s in slots if not 0 <= s < num_slots]
    if bad:
        raise ValueError(f"--line-slots {bad} outside 0..{num_slots - 1}")
    return slots


def load_frames(args) -> list:
    """Loaders of the inputs, checked before anything is written (ValueError / ImageError)."""
    if args.gt is not None and not args.images:
        raise ValueError("--gt needs IMAGE files")
    if args.top_k < 1:
        raise ValueError("--top-k must be at least 1")
    if not args.images:
        frame = records.demo_frame()
        return [lambda: frame]
    missing = [str(p) for p in args.images if not p.is_file()]
    if missing:
        raise ValueError(f"image not found: {', '.join(missing)}")
    if args.gt is not None:
        from ctrlc_core.data.formats import load_records

        load_records(args.gt)  # a bad GT file fails here, once
        return [lambda p=p: records.gt_frame(p, args.gt) for p in args.images]
    return [lambda p=p: inputs.image_frame(p) for p in args.images]


def _file_of(frame):
    """The frame's image file, or None (an array, a crop rendered in memory)."""
    p = getattr(frame.record, "image_path", None)
    return str(p) if p is not None and Path(p).is_file() else None


def auto_line(image, path=None) -> str:
    """What ``ctrlc calibrate``'s default (auto) answers for this image, and why (from its file
    ``path`` where it has one, whose EXIF focal may centre the classical FoV prior)."""
    from ctrlc_core.auto import choose
    from ctrlc_core.calibrate import ClassicalCalibrator

    classical = ClassicalCalibrator().calibrate(path if path is not None else image)
    state = f"{classical.status}, confidence {classical.confidence:.2f}"
    if choose(classical.status, True) == "network":
        return (f"ctrlc calibrate (auto, the default) answers this image with the network: the classical estimator "
                f"finds too few segments ({state})")
    return (f"ctrlc calibrate (auto, the default) answers this image with the classical estimator ({state}); "
            "the network shown here answers only where that one finds too few segments")


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    return run_stoppable(run, args)  # --serve's wait ends with Ctrl-C by design, inside run


def run(args) -> int:
    try:
        loaders = load_frames(args)
        calibrator, banner, network_line = build_network(args)
        slots = parse_slots(args.line_slots, calibrator.config.max_lines)
        first = loaders[0]()  # a bad first image fails before anything is written
        layers = calibrator.config.dec_layers
        if args.layer is not None and not 0 <= args.layer < layers:
            raise ValueError(f"--layer must lie in 0..{layers - 1} (this network has {layers} decoder layers)")
    except (ValueError, ImageError, CheckpointLoadError) as err:
        print(f"error: {cli_text(err)}", file=sys.stderr)
        return 2
    cfg = calibrator.config
    top_k = len(slots) if slots else args.top_k
    blueprint = blueprints.attention_inspector_blueprint(first.record.width, first.record.height, ("zenith", "fov", "horizon"),
                                                         cfg.nheads, top_k)
    try:
        sink = rerun_sinks.setup(args, APP_ID, blueprint, DEFAULT_SAVE)
    except OSError as err:
        print(f"error: {cli_text(err)}", file=sys.stderr)
        return 2
    if banner == UNTRAINED:
        print("note: running the UNTRAINED network (random weights)" + ("" if args.untrained else "; no --checkpoint and no shipped weights"))
    elif args.checkpoint is None:
        print(f"note: {cli_text(shipped_note(shipped_checkpoint(), alternatives=False))}" + ("; --config ignored (the shipped weights have their own)" if args.config else ""))
    many = len(loaders) > 1
    skipped = 0
    for f, loader in enumerate(tqdm(loaders, desc="images", unit="image", disable=not many)):
        try:
            frame = first if f == 0 else loader()
            ins = calibrator.inspect(frame.image)
        except (ImageError, ValueError) as err:
            print(f"skipped: {cli_text(err)}", file=sys.stderr)
            skipped += 1
            continue
        truth = frame.record if frame.is_truth else None
        image = frame.image
        if image.shape[1] != ins.grid.image_size[0] or image.shape[0] != ins.grid.image_size[1]:
            image = cv2.resize(image, ins.grid.image_size, interpolation=cv2.INTER_LINEAR)
        header = (f"{banner}\n\n" if banner else "") + f"# {frame.record.name}"
        details = (f"{network_line}\n\n" if network_line else "") + (f"{frame.source}, {image.shape[1]}x{image.shape[0]}\n\n"
                                                                      f"{auto_line(frame.image, _file_of(frame))}")
        errors = rerun_attention.log_inspection(ins, image, header, truth, tick=(lambda l, f=f: FRAME_STRIDE * f + l) if many else (lambda l: l),
                                                top_k=top_k, chosen_slots=slots, frame=f if many else None, details=details)
        cal = ins.calibration
        print(f"{frame.record.name}: {ins.num_layers} decoder layers, last: pitch {cal.pitch_deg:+.2f}, roll {cal.roll_deg:+.2f}, "
              f"vfov {cal.vfov_deg:.1f} deg" + (f", horizon error {errors[-1]['horizon_error']:.4f}" if truth is not None else ""))
    if skipped:
        print(f"{skipped} of {len(loaders)} images skipped (exit code 2)", file=sys.stderr)
    code = rerun_sinks.finish(sink, args, open_at=None if args.layer is None else (P.LAYER, args.layer))  # first image's
    return 2 if skipped else code


if __name__ == "__main__":
    sys.exit(main())
