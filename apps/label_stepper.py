"""Step through label generation (paper §3.3, Fig. 3) in Rerun, one stage per tick of the
``stage`` timeline. The trace shown is the one training labels the image with
(``CalibrationDataset.label_trace``: the dataset's segments, line sample, seed and focal).

    python -m apps.label_stepper                          # the embedded demo scene (saves out/label_stepper.rrd)
    python -m apps.label_stepper --synthetic 7            # a rendered scene (true VPs known)
    python -m apps.label_stepper IMG.jpg --gt yud_train/gt.csv          # an image with its GT
    python -m apps.label_stepper IMG.jpg --pitch-deg 5 --roll-deg -2 --vfov-deg 60
    python -m apps.label_stepper IMG.jpg                  # no GT: ctrlc calibrate's estimate, marked NOT ground truth
    python -m apps.label_stepper --panorama PANO.jpg --pitch-deg 10 --roll-deg 3 --vfov-deg 60
    python -m apps.label_stepper --dataset synthetic --frames 20        # many images on the frame timeline
    python -m apps.label_stepper --serve                  # web viewer on 127.0.0.1 only

Sinks (Rerun's own flags): ``--save PATH``, ``--serve``, ``--connect``, ``--stdout``, ``--spawn``;
with none (or ``--headless``, or no display) it saves an .rrd and prints how to open it.
``--png PATH`` also writes the final labels as a PNG overlay (a missing folder of ``--save`` or
``--png`` is created, and said so). Entity paths: ``ctrlc_viz/rerun_paths.py`` (and the README).
Bad input: one line on stderr, exit code 2; so is an image of ``--dataset`` that is skipped
(the others are still logged). SIGTERM and SIGHUP stop it as Ctrl-C does.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
from pathlib import Path

from tqdm import tqdm

from ctrlc_core import labels as LB
from ctrlc_core import lines as L
from ctrlc_core.calibrate import CheckpointLoadError, build_calibrator
from ctrlc_core.data import records
from ctrlc_core.imageio import ImageError
from ctrlc_viz import blueprints, outputs, overlay, rerun_labels, rerun_sinks
from ctrlc_viz import rerun_paths as P

from . import inputs
from .flags import cli_text
from .signals import run_stoppable

APP_ID = "ctrlc_label_stepper"
DEFAULT_SAVE = "out/label_stepper.rrd"
FRAME_STRIDE = 10  # dataset mode: frame f's stage s is at stage = 10 f + s


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description="Step through CTRL-C label generation (§3.3) in Rerun.",
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("image", nargs="?", type=Path, help="an image file (default: the embedded demo scene)")
    src = p.add_argument_group("input")
    src.add_argument("--synthetic", type=int, metavar="SEED", help="a rendered synthetic street scene (true VPs known)")
    src.add_argument("--panorama", type=Path, help="an equirectangular panorama: label a perspective crop of it")
    src.add_argument("--gt", type=Path, metavar="FILE", help="ground truth of IMAGE: York Urban gt.csv or any format `ctrlc evaluate` reads")
    src.add_argument("--pitch-deg", type=float, help="ground-truth pitch of IMAGE, or the panorama crop's pitch (default 0)")
    src.add_argument("--roll-deg", type=float, help="ground-truth roll of IMAGE, or the crop's roll (default 0)")
    src.add_argument("--vfov-deg", type=float, help="ground-truth vertical FoV of IMAGE, or the crop's (default 60)")
    src.add_argument("--yaw-deg", type=float, default=0.0, help="panorama crop's yaw")
    src.add_argument("--size", default="640x480", help="size of synthetic scenes and panorama crops (default 640x480)")
    src.add_argument("--checkpoint", help="weights for the estimate of a plain image (default: the shipped demo weights, else the classical estimator)")
    ds = p.add_argument_group("many images (frame timeline)")
    ds.add_argument("--dataset", metavar="DIR_OR_CSV", help="'synthetic', a GT file or folder, a panorama folder or an image folder")
    ds.add_argument("--frames", type=int, default=20, help="how many images of --dataset (default 20)")
    ds.add_argument("--start", type=int, default=0, help="first image (or seed) of --dataset")
    tr = p.add_argument_group("label generation")
    tr.add_argument("--num-lines", type=int, default=L.DEFAULT_NUM_SAMPLES,
                    help="line slots of the network input (default 512); the trace uses every segment, as training does")
    tr.add_argument("--num-pairs", type=int, default=LB.DEFAULT_NUM_PAIRS)
    tr.add_argument("--seed", type=int, default=0)
    tr.add_argument("--last-stage", type=int, default=rerun_labels.NUM_STAGES, choices=range(1, rerun_labels.NUM_STAGES + 1),
                    metavar="1..9", help="stop after this stage")
    tr.add_argument("--stage", type=int, default=None, choices=range(1, rerun_labels.NUM_STAGES + 1), metavar="1..9",
                    help="open the viewer at this stage (--serve's URL, and the `ctrlc view --at` hint of a saved "
                         "recording; default: the last logged stage)")
    p.add_argument("--png", type=Path, help="also write the final labels of the (last) image as a PNG overlay")
    rerun_sinks.add_sink_args(p)
    return p


def plan(args) -> tuple[str, int, object]:
    """Check the arguments and say what runs -> (description, number of frames, iterator of
    loaders). Raises ValueError for bad arguments; nothing is read or written yet except the
    single input (so that a bad image fails before any output)."""
    size = inputs.parse_size(args.size)
    chosen = [n for n, v in (("IMAGE", args.image), ("--synthetic", args.synthetic), ("--panorama", args.panorama),
                             ("--dataset", args.dataset)) if v is not None]
    if len(chosen) > 1:
        raise ValueError(f"choose one input: {' and '.join(chosen)} given")
    if args.gt is not None and args.image is None:
        raise ValueError("--gt needs an IMAGE")
    if args.num_pairs < 1 or args.num_lines < 1:
        raise ValueError("--num-pairs and --num-lines must be >= 1")
    if args.stage is not None and args.stage > args.last_stage:
        raise ValueError(f"--stage {args.stage} is after --last-stage {args.last_stage}")
    if args.dataset is not None:
        return inputs.dataset_frames(args.dataset, args.frames, args.start, size, args.seed)
    if args.synthetic is not None:
        frame = records.synthetic_frame(args.synthetic, size)
    elif args.panorama is not None:
        deg = dict(pitch_deg=args.pitch_deg or 0.0, roll_deg=args.roll_deg or 0.0, vfov_deg=args.vfov_deg or 60.0)
        frame = inputs.panorama_frame(args.panorama, size, yaw_deg=args.yaw_deg, **deg)
    elif args.image is not None:
        if not args.image.is_file():
            raise ValueError(f"image not found: {args.image}")
        if args.gt is not None:
            frame = records.gt_frame(args.image, args.gt)
        else:
            frame = inputs.image_frame(args.image, args.pitch_deg, args.roll_deg, args.vfov_deg)
    else:
        frame = records.demo_frame()
    return frame.source, 1, iter([lambda: frame])


def label(frame: records.Frame, args) -> tuple[LB.PseudoVPTrace, rerun_labels.LabelScene]:
    """The trace training labels this image with: the dataset's LSD segments, line sample, seed
    and focal (``CalibrationDataset.label_trace`` with the generator ``ds[0]`` would use)."""
    import dataclasses

    from ctrlc_core.data.dataset import CalibrationDataset, DatasetOptions, SampleError

    rec = dataclasses.replace(frame.record, image=frame.image)
    options = DatasetOptions(num_lines=args.num_lines, pseudo_vp_pairs=args.num_pairs)
    try:
        prepared, trace = CalibrationDataset([rec], options, seed=args.seed).label_trace(rec, np.random.default_rng([args.seed, 0]))
    except SampleError:  # no segment at all: an empty trace (every stage says so)
        trace = LB.pseudo_vp_trace(np.zeros((0, 4)), rec.zenith_vp, rec.horizon, num_pairs=args.num_pairs, seed=args.seed)
        prepared = None
    lsd_count = 0 if prepared is None else len(prepared.segments_px)
    truth = "ground truth" if frame.is_truth else f"**{frame.truth}**"
    header = f"# {rec.name}\n\n{frame.source}, {rec.width}x{rec.height}\n\nhorizon and zenith VP: {truth}"
    scene = rerun_labels.LabelScene(frame.image, rec.zenith_vp, rec.horizon, frame.K_n, frame.up, frame.focal_px,
                                    frame.is_truth, frame.true_vps, header, lsd_count)
    return trace, scene


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    return run_stoppable(run, args)  # --serve's wait ends with Ctrl-C by design, inside run


def run(args) -> int:
    try:
        description, count, loaders = plan(args)
        calibrator, notes = build_calibrator(args.checkpoint) if args.checkpoint or args.dataset or args.image else (None, [])
        notes = [cli_text(n) for n in notes]
    except (ValueError, ImageError, CheckpointLoadError) as err:  # DatasetFormatError is a ValueError
        print(f"error: {cli_text(err)}", file=sys.stderr)
        return 2
    dataset = args.dataset is not None
    loaders = iter(loaders)
    first = None
    skipped: list[str] = []
    try:  # the first frame fixes the view bounds of the blueprint
        while first is None:
            first = _load(next(loaders), calibrator, notes, dataset, skipped)
    except StopIteration:
        print("error: no usable image", file=sys.stderr)
        return 2
    except (ValueError, ImageError) as err:
        print(f"error: {cli_text(err)}", file=sys.stderr)
        return 2
    blueprint = blueprints.label_stepper_blueprint(first.record.width, first.record.height, dataset=dataset)
    try:
        if args.png is not None:
            outputs.prepare_output(args.png, "--png")
        sink = rerun_sinks.setup(args, APP_ID, blueprint, DEFAULT_SAVE)
    except OSError as err:
        print(f"error: {cli_text(err)}", file=sys.stderr)
        return 2
    print(f"input: {description}")
    frames = _chain(first, loaders, calibrator, notes, dataset, skipped)
    last = None
    for f, frame in enumerate(tqdm(frames, total=count, desc="frames", unit="image", disable=not dataset)):
        trace, scene = label(frame, args)
        if dataset:
            rerun_labels.log_label_trace(trace, scene, tick=lambda s, f=f: FRAME_STRIDE * f + s, frame=f, last_stage=args.last_stage)
            rerun_labels.log_vp_errors(trace, scene)
        else:
            rerun_labels.log_label_trace(trace, scene, last_stage=args.last_stage)
            print(f"horizon and zenith: {frame.truth}")
            for line in trace.summary():
                print(line)
        last = (frame, trace)
    png_failed = False
    if args.png is not None and last is not None:
        frame, trace = last
        try:
            overlay.save_png(args.png, overlay.label_overlay(frame.image, rerun_labels.segments_px(trace, frame.record.width, frame.record.height),
                                                             trace, frame.record.horizon, frame.record.zenith_vp, frame.is_truth))
            print(f"wrote {args.png}")
        except OSError as err:  # the recording is still finished (and served)
            print(f"error: {cli_text(err)}", file=sys.stderr)
            png_failed = True
    if skipped:
        print(f"{len(skipped)} of {count} images skipped (exit code 2)", file=sys.stderr)
    open_at = None if args.stage is None else (P.STAGE, args.stage)  # frame 0's stage in --dataset runs
    code = rerun_sinks.finish(sink, args, open_at=open_at)
    return 2 if skipped or png_failed else code


def _load(loader, calibrator, notes, dataset: bool, skipped: list):
    """Run one loader; estimate the geometry a frame lacks. In dataset mode a bad image is
    reported in one line, added to ``skipped`` and skipped (None)."""
    try:
        frame = loader()
    except (ImageError, ValueError) as err:
        if not dataset:
            raise
        print(f"skipped: {cli_text(err)}", file=sys.stderr)
        skipped.append(str(err))
        return None
    if not frame.has_geometry:
        frame = records.with_estimate(frame, calibrator, notes)
    return frame


def _chain(first, loaders, calibrator, notes, dataset, skipped):
    yield first
    for loader in loaders:
        frame = _load(loader, calibrator, notes, dataset, skipped)
        if frame is not None:
            yield frame


if __name__ == "__main__":
    sys.exit(main())
