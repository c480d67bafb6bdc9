"""The ``ctrlc`` command.

    ctrlc calibrate IMAGE... [--checkpoint PATH] [--config NAME] [--method auto|network|classical] [--refine]
                             [--json PATH|-] [--overlay DIR] [--device cpu|cuda] [--precision fp32|bf16]
                             [--focal-px F | --vfov-deg V | --exif] [--no-exif-prior]
    ctrlc evaluate DATA [--format auto|yud|official|hlw|ecd] [--method ...] [--checkpoint PATH] [--refine]
                        [--compare classical|network:CKPT[+refine]]... [--layers] [--json PATH] [--csv PATH]
                        [--curve PNG] [--no-exif-prior]
    ctrlc colmap DATABASE --image-path DIR [--method auto|classical|network] [--checkpoint PATH]
                 [--camera-mode auto|per-image|per-folder|single] [--overwrite] [--no-exif] [--report PATH]
    ctrlc build-benchmark PANO_DIR OUT_DIR [options of apps.build_benchmark]
    ctrlc export-checkpoint RUN_DIR_or_PTH OUT.pth [--fp16] [--log PATH] [--run-config PATH] [--no-card] [--train-command TEXT]...
    ctrlc train [--config cpu-small|paper] [--data SPEC]... [--out DIR] [--resume DIR] [--FIELD VALUE | --set FIELD=VALUE]...

IMAGE may be a file, a folder (its images, not recursive) or a quoted glob. Results go to stdout
(one line per image) or, with ``--json``, to a JSON Lines file written and flushed image by
image (``-`` = stdout; a failed image gives an ``{"image", "error"}`` line). Bad images get a
one-line error on stderr, the batch continues, and the exit code is 2 if any image failed.

Adding a subcommand is one function decorated with ``@command`` that adds its parser and sets
``func`` (see ``add_calibrate``).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path

from .flags import cli_text

EXIT_OK = 0
EXIT_BAD_INPUT = 2

COMMANDS: list[Callable[[argparse._SubParsersAction], None]] = []


def command(add_parser: Callable) -> Callable:
    """Register a function ``add(subparsers)`` that adds one subcommand (and sets ``func``)."""
    COMMANDS.append(add_parser)
    return add_parser


def error(msg: str) -> None:
    """One line on stderr (without breaking a progress bar)."""
    msg = " ".join(cli_text(msg).split())
    try:
        from tqdm import tqdm

        tqdm.write(msg, file=sys.stderr)
    except Exception:  # pragma: no cover
        print(msg, file=sys.stderr)


# ---------------------------------------------------------------------------------------------
# calibrate
# ---------------------------------------------------------------------------------------------


def _overlay_path(folder: Path, image: str, used: set[str]) -> Path:
    stem = Path(image).stem or "image"
    name, k = f"{stem}.png", 2
    while name in used:
        name, k = f"{stem}_{k}.png", k + 1
    used.add(name)
    return folder / name


def _human(cal) -> str:
    status = cal.status
    if "classical_status" in cal.extras:
        note = f", {status}: see the JSON's classical_* fields" if status != "ok" else ""
    else:
        note = {"no_lines": ", no_lines: no segment found, the network's answer from the image alone",
                "few_lines": ", few_lines: fewer than 3 segments"}.get(status, "")
    if "refinement" in cal.extras:
        note += ", refined" if cal.refined else ", network's answer kept: see the JSON's refinement messages"
    conf = f", confidence {cal.confidence:.2f}" if cal.confidence is not None else ""
    source = f" {cal.focal_source}" if cal.focal_source != "estimated" else ""
    return (f"{cal.image}: pitch {cal.pitch_deg:+.2f} deg, roll {cal.roll_deg:+.2f} deg, "
            f"vfov {cal.vfov_deg:.2f} deg, focal {cal.focal_px:.1f} px{source} ({cal.method}{conf}{note})")


def _add_exif_prior_flag(p) -> None:
    """``--no-exif-prior``, shared by calibrate and evaluate."""
    p.add_argument("--no-exif-prior", action="store_true",
                   help="classical estimator: ignore a file's EXIF focal (by default it centres the FoV prior; the focal is "
                        "still estimated, the JSON's focal_prior says from what)")


@command
def add_calibrate(sub) -> None:
    from ctrlc_core.model import config_names

    p = sub.add_parser("calibrate", help="pitch, roll, FoV and horizon of images",
                       description="Calibrate images: pitch, roll, vertical FoV, horizon and zenith VP.")
    p.add_argument("images", nargs="+", metavar="IMAGE", help="image files, folders or quoted globs")
    p.add_argument("--checkpoint", metavar="PATH", help="trained weights (this project's or an official CTRL-C checkpoint)")
    p.add_argument("--config", choices=config_names(), default=None,
                   help="model architecture (default: from the checkpoint, else paper)")
    p.add_argument("--method", choices=("auto", "network", "classical"), default="auto",
                   help="auto (default): the classical estimator, the network (--checkpoint, else the shipped demo "
                        "weights) where it finds too few segments; network: the network alone; classical: the "
                        "line-based estimator alone")
    p.add_argument("--json", metavar="PATH", help="write JSON Lines (one object per image; - for stdout)")
    p.add_argument("--lines", action="store_true", help="include per-line segments, scores and labels in the JSON")
    p.add_argument("--overlay", metavar="DIR", help="write one PNG overlay per image into DIR")
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    p.add_argument("--precision", choices=("fp32", "bf16", "mixed"), default="fp32",
                   help="network only. bf16: the fast path (bf16 backbone, feed-forward and attention "
                        "products); mixed: bf16 backbone, float32 transformer (closer to fp32, slower)")
    p.add_argument("--refine", action="store_true",
                   help="network: refit the zenith VP and horizon to the network's line scores (JSON: refined "
                        "true/false; see docs/CALIBRATE.md)")
    p.add_argument("--batch-size", type=int, default=1, metavar="N", help="images per network forward (default 1)")
    p.add_argument("--seed", type=int, default=0, help="seed of the line sampling / classical estimator")
    p.add_argument("--max-side", type=int, default=None, metavar="PX",
                   help="process images larger than this on a downscaled copy (default 2048)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    _add_exif_prior_flag(p)
    known = p.add_mutually_exclusive_group()
    known.add_argument("--focal-px", type=float, default=None, metavar="F",
                       help="known focal length in pixels of the original image: only the rotation is estimated")
    known.add_argument("--vfov-deg", type=float, default=None, metavar="V", help="known vertical field of view in degrees (as --focal-px)")
    known.add_argument("--exif", action="store_true",
                       help="read the focal from each file's EXIF (35 mm equivalent, or focal length with the focal-plane "
                            "resolution); estimated where it has none (the JSON's focal_source says which)")
    p.set_defaults(func=run_calibrate)


def _setup_calibrator(args, refine: bool | None = None):
    """-> the calibrator of ``calibrate.build_calibrator`` for the parsed options (its notes on
    stderr), or None after a one-line error. ``refine``: the line-score refinement (default:
    ``args.refine``)."""
    from ctrlc_core import calibrate as C
    from ctrlc_core.imageio import MAX_SIDE_PX, MIN_SIDE_PX
    from ctrlc_core.preprocess import PreprocessOptions

    if args.max_side is not None and args.max_side < MIN_SIDE_PX:
        error(f"ctrlc {args.command}: --max-side must be at least {MIN_SIDE_PX}")
        return None
    options = PreprocessOptions(seed=args.seed, max_side=args.max_side or MAX_SIDE_PX)
    focal = None
    if getattr(args, "focal_px", None) is not None or getattr(args, "vfov_deg", None) is not None or getattr(args, "exif", False):
        try:
            focal = C.KnownFocal(focal_px=args.focal_px, vfov_deg=args.vfov_deg, exif=args.exif)
        except ValueError as err:
            error(f"ctrlc {args.command}: {err}")
            return None
    try:
        refine = getattr(args, "refine", False) if refine is None else refine
        calibrator, notes = C.build_calibrator(args.checkpoint, args.method, args.config, args.device, args.precision,
                                               options, refine=refine, focal=focal,
                                               exif_prior=not getattr(args, "no_exif_prior", False))
    except (ValueError, C.CheckpointLoadError) as err:
        error(f"ctrlc {args.command}: {err}")
        return None
    for note in notes:
        error(f"ctrlc {args.command}: {note}")
    return calibrator


def _open_output(path: str | None, command_name: str):
    """``--json`` target: None, stdout for ``-``, or a new file; False after a one-line error."""
    if not path:
        return None
    if path == "-":
        return sys.stdout
    from ctrlc_viz.outputs import prepare_output

    try:
        prepare_output(path, "--json")
        return open(path, "w", encoding="utf-8")
    except OSError as err:
        error(f"ctrlc {command_name}: cannot write {path}: {err.strerror or err}")
        return False


def run_calibrate(args) -> int:
    from tqdm import tqdm

    from ctrlc_core.calibrate import calibrate_paths
    from ctrlc_core.imageio import expand_inputs

    if args.batch_size < 1:
        error("ctrlc calibrate: --batch-size must be at least 1")
        return EXIT_BAD_INPUT
    calibrator = _setup_calibrator(args)
    if calibrator is None:
        return EXIT_BAD_INPUT
    overlay_dir = None
    if args.overlay:
        from ctrlc_viz.outputs import prepare_folder

        try:
            overlay_dir = prepare_folder(args.overlay, "--overlay")
        except OSError as err:
            error(f"ctrlc calibrate: {err}")
            return EXIT_BAD_INPUT
    out = _open_output(args.json, "calibrate")
    if out is False:
        return EXIT_BAD_INPUT

    inputs = expand_inputs(args.images)
    failed = done = 0
    used_names: set[str] = set()
    bar = tqdm(total=len(inputs), desc="calibrate", unit="img", disable=args.no_progress or len(inputs) < 2, file=sys.stderr)
    try:
        for result in calibrate_paths(inputs, calibrator, batch_size=args.batch_size):
            bar.update(1)
            if result.ok:
                record = result.calibration.to_json_dict(include_lines=args.lines)
                if overlay_dir is not None:  # an overlay that cannot be written fails this image, in its one line
                    from ctrlc_viz.calibration import save_calibration_overlay

                    target = _overlay_path(overlay_dir, result.path, used_names)
                    try:
                        save_calibration_overlay(target, result.image.rgb, result.calibration)
                    except OSError as err:
                        record["error"] = f"{result.path}: cannot write overlay {target}: {err}"
                if out is not sys.stdout:
                    tqdm.write(_human(result.calibration), file=sys.stdout)
            else:
                record = {"image": result.path, "error": result.error}
            if out is not None:
                out.write(json.dumps(record, allow_nan=False) + "\n")
                out.flush()
            if "error" in record:
                failed += 1
                error(f"ctrlc calibrate: {record['error']}")
            else:
                done += 1
    finally:
        bar.close()
        if out is not None and out is not sys.stdout:
            out.close()
    if len(inputs) > 1 or failed:
        error(f"ctrlc calibrate: {done} image(s) calibrated, {failed} failed")
    return EXIT_BAD_INPUT if failed else EXIT_OK


# ---------------------------------------------------------------------------------------------
# evaluate
# ---------------------------------------------------------------------------------------------

@command
def add_evaluate(sub) -> None:
    from ctrlc_core.data.formats import DATA_FORMATS
    from ctrlc_core.model import config_names

    p = sub.add_parser("evaluate", help="score methods on a dataset with ground truth",
                       description="Run the network, the network with the line-score refinement, the classical "
                                   "estimator or several of them over a dataset and report the paper's metrics "
                                   "(up/pitch/roll/FoV errors, horizon AUC, line-classification accuracy, "
                                   "AUC@1/5/10 deg, per decoder layer), using only the ground truth the dataset has.")
    p.add_argument("data", metavar="DATA", help="York Urban gt.csv or .mat root, an official GSV/SUN360 list (or a "
                                              "build-benchmark folder's CSV), an HLW csv, or an ECD folder")
    p.add_argument("--format", choices=DATA_FORMATS, default="auto")
    p.add_argument("--root", metavar="DIR", help="folder the paths of an official list or HLW csv are relative to")
    p.add_argument("--method", choices=("auto", "network", "classical"), default="auto",
                   help="auto (default): the classical estimator, the network (--checkpoint, else the shipped demo "
                        "weights) where it finds too few segments; network: the network alone; classical: the "
                        "line-based estimator alone")
    p.add_argument("--checkpoint", metavar="PATH")
    p.add_argument("--config", choices=config_names(), default=None)
    p.add_argument("--refine", action="store_true",
                   help="network: score network alone AND network + line-score refinement (same forward)")
    p.add_argument("--compare", action="append", default=[], metavar="METHOD",
                   help="also score METHOD on the same images: classical, network:CKPT or network:CKPT+refine "
                        "(repeatable)")
    p.add_argument("--layers", action="store_true", help="network: the per-decoder-layer table (the paper's Table 5)")
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    p.add_argument("--precision", choices=("fp32", "bf16", "mixed"), default="fp32")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-side", type=int, default=None, metavar="PX")
    p.add_argument("--limit", type=int, default=None, metavar="N", help="only the first N images")
    p.add_argument("--json", metavar="PATH", help="per-image errors of every method as JSON Lines, then a summary line")
    p.add_argument("--csv", metavar="PATH", help="per-image errors of every method as CSV")
    p.add_argument("--curve", metavar="PNG", help="cumulative horizon-error curves of every method on one plot "
                                                 "(the paper's Fig. 4)")
    _add_exif_prior_flag(p)
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=run_evaluate)


def _compare_spec(spec: str):
    """``classical`` | ``network:CKPT`` | ``network:CKPT+refine`` -> (method, checkpoint, refine), or None."""
    if spec == "classical":
        return "classical", None, False
    if spec.startswith("network:"):
        ckpt, refine = spec[len("network:"):], spec.endswith("+refine")
        ckpt = ckpt[: -len("+refine")] if refine else ckpt
        if ckpt:
            return "network", ckpt, refine
    return None


def _evaluation_methods(args, primary):
    """The methods of ``ctrlc evaluate`` (``evaluate.EvalMethod``): the primary calibrator, then
    each ``--compare``; network variants of one checkpoint share one forward. -> (methods, the
    label of the primary result), or None after a one-line error."""
    from ctrlc_core import calibrate as C
    from ctrlc_core.evaluate import EvalMethod
    from ctrlc_core.refine import DEFAULT_REFINE

    network = primary.method == "network"
    if args.refine and not network:
        error("ctrlc evaluate: --refine applies to --method network only; ignored")
    if args.layers and not network and not any(c.startswith("network:") for c in args.compare):
        error("ctrlc evaluate: --layers applies to the network only; ignored")
    base = primary.method
    variants = {base: None}
    if args.refine and network:
        variants[f"{base}+refine"] = DEFAULT_REFINE
    methods = [EvalMethod(primary, variants, layers=args.layers and network)]
    by_checkpoint = {args.checkpoint: methods[0]} if network else {}
    for spec in args.compare:
        parsed = _compare_spec(spec)
        if parsed is None:
            error(f"ctrlc evaluate: --compare {spec}: expected classical, network:CKPT or network:CKPT+refine")
            return None
        kind, ckpt, refine = parsed
        if kind == "classical":
            if not any(m.calibrator.method == "classical" for m in methods):
                methods.append(EvalMethod(C.ClassicalCalibrator(primary.options, exif_prior=not args.no_exif_prior),
                                          {"classical": None}))
            continue
        m = by_checkpoint.get(ckpt)
        if m is None:
            try:
                calibrator, notes = C.build_calibrator(ckpt, "network", args.config, args.device, args.precision,
                                                       primary.options)
            except (ValueError, C.CheckpointLoadError) as err:
                error(f"ctrlc evaluate: --compare {spec}: {err}")
                return None
            for note in notes:
                error(f"ctrlc evaluate: --compare {spec}: {note}")
            m = by_checkpoint[ckpt] = EvalMethod(calibrator, {}, layers=args.layers)
            methods.append(m)
        label = next(k for k in m.variants) if m.variants else f"network:{ckpt}"
        label = label.removesuffix("+refine")
        m.variants.setdefault(f"{label}+refine" if refine else label, DEFAULT_REFINE if refine else None)
    primary_label = f"{base}+refine" if args.refine and network else base
    return methods, primary_label


def _writable(path: str | None, what: str) -> bool:
    """Create ``path``'s missing folder (and say so); False (after a one-line error) where it
    cannot be made."""
    from ctrlc_viz.outputs import prepare_output

    if path and path != "-":
        try:
            prepare_output(path, what)
        except OSError as err:
            error(f"ctrlc evaluate: cannot write {what} {path}: {err}")
            return False
    return True


def run_evaluate(args) -> int:
    import csv

    from tqdm import tqdm

    from ctrlc_core import evaluate as E
    from ctrlc_core import report
    from ctrlc_core.data.formats import DatasetFormatError, load_records
    from ctrlc_core.jsonable import json_ready

    try:
        fmt, records = load_records(args.data, args.format, args.root)
    except (DatasetFormatError, OSError) as err:
        hint = "; or pass --format" if "cannot tell the format" in str(err) else ""
        error(f"ctrlc evaluate: {err}{hint}")
        return EXIT_BAD_INPUT
    if args.limit is not None:
        records = records[: max(0, args.limit)]
    if not records:
        error(f"ctrlc evaluate: no images in {args.data}")
        return EXIT_BAD_INPUT
    if not (_writable(args.csv, "--csv") and _writable(args.curve, "--curve")):
        return EXIT_BAD_INPUT
    calibrator = _setup_calibrator(args, refine=False)
    if calibrator is None:
        return EXIT_BAD_INPUT
    setup = _evaluation_methods(args, calibrator)
    if setup is None:
        return EXIT_BAD_INPUT
    methods, primary = setup

    out = _open_output(args.json, "evaluate")
    if out is False:
        return EXIT_BAD_INPUT
    labels = [label for m in methods for label in m.variants]
    bar = tqdm(total=len(records), desc=f"evaluate {', '.join(labels)}", unit="img", disable=args.no_progress, file=sys.stderr)
    try:
        run = E.run_methods(records, methods, progress=lambda: bar.update(1))
    finally:
        bar.close()
    for problem in run.errors:
        error(f"ctrlc evaluate: {problem}")
    failed = len(run.errors)
    try:
        if out is not None and run.results:
            for label, res in run.results.items():
                for row in res.rows:
                    out.write(json.dumps(json_ready({"method": label, **row}), allow_nan=False) + "\n")
            precisions = {k: m.calibrator.precision for m in methods for k in m.variants}  # what ran (None: no network)
            summary = {"summary": run.results[primary].summary, "method": calibrator.method, "label": primary,
                       "format": fmt, "checkpoint": args.checkpoint, "failed": failed,
                       "precision": calibrator.precision,
                       "precision_requested": args.precision if calibrator.method == "network" else None,
                       "method_precisions": precisions,
                       "methods": {k: r.summary for k, r in run.results.items()},
                       "layers": {k: [r.summary for r in rs] for k, rs in run.layer_results.items()}}
            out.write(json.dumps(json_ready(summary), allow_nan=False) + "\n")
            out.flush()
    finally:
        if out is not None and out is not sys.stdout:
            out.close()
    if not run.results:
        error("ctrlc evaluate: no image could be evaluated")
        return EXIT_BAD_INPUT
    print("\n".join(report.summary_lines(run.results[primary].summary, primary, fmt, len(records), failed)))
    print()
    print(report.format_tables({k: r.summary for k, r in run.results.items()},
                          {k: [r.summary for r in rs] for k, rs in run.layer_results.items()}))
    try:
        if args.csv:
            with open(args.csv, "w", newline="", encoding="utf-8") as fh:
                writer = csv.DictWriter(fh, fieldnames=E.CSV_COLUMNS)
                writer.writeheader()
                writer.writerows(E.csv_rows(run.results))
        if args.curve:
            from ctrlc_viz.curves import save_horizon_curves

            save_horizon_curves(args.curve, run.curves(), title=f"cumulative horizon error: {Path(args.data).name} ({fmt})")
    except OSError as err:
        error(f"ctrlc evaluate: cannot write {err.filename}: {err.strerror or err}")
        return EXIT_BAD_INPUT
    except ValueError as err:  # no finite horizon error to draw
        error(f"ctrlc evaluate: --curve: {err}")
        return EXIT_BAD_INPUT
    return EXIT_BAD_INPUT if failed else EXIT_OK


# ---------------------------------------------------------------------------------------------
# train
# ---------------------------------------------------------------------------------------------

_TRAIN_OWN_FLAGS = ("model_overrides", "data", "val", "out")


@command
def add_train(sub) -> None:
    import dataclasses

    from ctrlc_core.train.config import FIELD_HELP, RECIPES, TrainConfig, format_value

    p = sub.add_parser("train", help="train a CTRL-C network (one CPU, one GPU, or N GPUs under torchrun)",
                       description="Train CTRL-C: a recipe (--config), data sources mixed with weights, every "
                                   "field of the recipe overridable (--FIELD VALUE or --set FIELD=VALUE, "
                                   "--set model.FIELD=VALUE for the network). Under torchrun each process is "
                                   "one rank of DistributedDataParallel; batch-size is global. Writes "
                                   "OUT/config.json, OUT/log.jsonl, OUT/last.pth (resumable) and OUT/best.pth.")
    p.add_argument("--config", choices=sorted(RECIPES), default="cpu-small", help="the recipe (default cpu-small)")
    p.add_argument("--data", action="append", metavar="SPEC",
                   help="a training source, repeatable: synthetic[:W], panos:DIR[:W], list:PATH[:W] "
                        "(official GSV/SUN360 list, benchmark-builder CSV, York Urban, HLW, ECD); W = share of each epoch")
    p.add_argument("--val", action="append", metavar="list:PATH", help="an extra validation list, repeatable "
                                                                      "(held-out panoramas and synthetic scenes validate anyway)")
    p.add_argument("--out", metavar="DIR", help="run folder (default out/train/CONFIG; with --resume the checkpoint's folder)")
    p.add_argument("--resume", metavar="PATH", help="continue a run: its folder or a last.pth (its saved config, "
                                                  "then the options given here)")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="override any field (model.FIELD for the network), repeatable; applied after the --FIELD flags")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    from apps import train_views

    train_views.add_view_args(p)
    group = p.add_argument_group("recipe fields (see ctrlc_core/train/config.py TrainConfig; defaults from --config)")
    defaults = RECIPES["cpu-small"]
    for f in dataclasses.fields(TrainConfig):
        if f.name not in _TRAIN_OWN_FLAGS:
            group.add_argument(f"--{f.name.replace('_', '-')}", dest=f"field_{f.name}", metavar="V", default=None,
                               help=f"{FIELD_HELP[f.name]} (cpu-small: {format_value(getattr(defaults, f.name), str(f.type))})")
    p.set_defaults(func=run_train)


def run_train(args) -> int:
    import os

    from ctrlc_core.data.dataset import SampleError
    from ctrlc_core.train import RECIPES, NonFiniteLossError, TrainError, apply_overrides, load_resume_config, resume_path, train

    from apps import train_views

    main_rank = int(os.environ.get("RANK", "0")) == 0
    say = error if main_rank else (lambda msg: None)
    if args.replay:
        return train_views.run_replay(args, say)
    overrides = [(k.removeprefix("field_"), v) for k, v in vars(args).items() if k.startswith("field_") and v is not None]
    for item in args.set:
        if "=" not in item:
            say(f"ctrlc train: --set {item}: expected FIELD=VALUE")
            return EXIT_BAD_INPUT
        overrides.append(tuple(item.split("=", 1)))
    try:
        notes = []
        base = load_resume_config(args.resume, notes) if args.resume else RECIPES[args.config]
        for note in notes:
            say(f"ctrlc train: {note}")
        changes = dict(overrides)
        if args.data:
            changes["data"] = tuple(args.data)
        if args.val:
            changes["val"] = tuple(args.val)
        if args.no_progress:
            changes["progress"] = False
        if args.out:
            changes["out"] = args.out
        elif args.resume:
            changes["out"] = str(resume_path(args.resume).parent)
        else:
            changes["out"] = str(Path("out") / "train" / args.config)
        cfg = apply_overrides(base, changes)
    except TrainError as err:
        say(f"ctrlc train: {err}")
        return EXIT_BAD_INPUT
    views = None
    if main_rank and train_views.wants_views(args):
        try:
            views = train_views.open_views(args, cfg)
        except OSError as err:
            say(f"ctrlc train: {err}")
            return EXIT_BAD_INPUT
    result = None
    try:
        result = train(cfg, hooks=views.hooks if views else (), resume=args.resume, echo=say)
    except TrainError as err:
        say(f"ctrlc train: {err}")
        return EXIT_BAD_INPUT
    except NonFiniteLossError as err:
        say(f"ctrlc train: stopped: {err}")
        return 1
    except SampleError as err:  # a training source gave nothing usable, draw after draw
        say(f"ctrlc train: stopped: {err} (the last checkpoint is kept)")
        return EXIT_BAD_INPUT
    finally:
        if views is not None and result is None:  # an error: close the views, never hold
            views.close()
    code = _train_summary(result, say)
    if views is not None:  # interrupted: close without holding; done: hold if asked (--hold, --serve)
        views.close() if result.status == "interrupted" else views.finish(hold=args.hold)
    return code


def _train_summary(result, say) -> int:
    if result.status == "interrupted":
        say(f"ctrlc train: interrupted at step {result.step}; saved {result.checkpoint}; "
            f"continue with: ctrlc train --resume {result.run_dir}")
        return 130
    say(f"ctrlc train: {result.status} at step {result.step} (epoch {result.epoch}); checkpoint {result.checkpoint}")
    return EXIT_OK


# ---------------------------------------------------------------------------------------------
# export-checkpoint
# ---------------------------------------------------------------------------------------------


@command
def add_export_checkpoint(sub) -> None:
    p = sub.add_parser("export-checkpoint", help="a run's weights, for shipping (weights only, optional fp16, model card)",
                       description="Keep only the model weights (optionally float16, loaded back as float32), the "
                                   "model config and the provenance (training command and config, log summary, steps, "
                                   "date, torch version) of a run folder (its best.pth, else last.pth) or a checkpoint, "
                                   "written atomically; it loads strictly with --checkpoint. Also writes the model card "
                                   "OUT.json / OUT.md beside it (metrics: bench/eval_demo_checkpoint.py --card).")
    p.add_argument("source", metavar="RUN_DIR_or_PTH")
    p.add_argument("out", metavar="OUT.pth")
    p.add_argument("--fp16", action="store_true", help="store floating weights as float16 (half the size)")
    p.add_argument("--log", metavar="PATH", help="the run's log.jsonl (default: beside the checkpoint)")
    p.add_argument("--run-config", metavar="PATH", help="the run's config.json (default: beside the checkpoint)")
    p.add_argument("--no-card", action="store_true", help="do not write OUT.json / OUT.md")
    p.add_argument("--train-command", metavar="TEXT", action="append",
                   help="the commands that made the run, in order, repeatable (default: one command rebuilt "
                        "from the checkpoint's final config; a run resumed with other options needs them all)")
    p.set_defaults(func=run_export_checkpoint)


def run_export_checkpoint(args) -> int:
    import shlex

    from ctrlc_core.model.card import build_card, write_card
    from ctrlc_core.model.checkpoint import CheckpointLoadError, export_checkpoint, load_model
    from ctrlc_core.model.official import read_checkpoint
    from ctrlc_core.train import TrainError, run_files, summarize_log, train_command

    out = Path(args.out)
    if out.suffix != ".pth":
        error(f"ctrlc export-checkpoint: {out}: the output must end in .pth")
        return EXIT_BAD_INPUT
    try:
        ckpt, log, run_config = run_files(args.source)
        log = Path(args.log) if args.log else log
        run_config = Path(args.run_config) if args.run_config else run_config
        for what, path in (("--log", args.log), ("--run-config", args.run_config)):
            if path and not Path(path).is_file():
                raise TrainError(f"{what} {path}: no such file")
        words = ["ctrlc", "export-checkpoint", str(args.source), str(args.out)] + (["--fp16"] if args.fp16 else [])
        words += ["--log", args.log] if args.log else []
        words += ["--run-config", args.run_config] if args.run_config else []
        for command in args.train_command or []:
            words += ["--train-command", command]
        prov = {"export_command": shlex.join(words)}
        if run_config is not None:
            prov["run_config"] = json.loads(run_config.read_text())
        if log is not None:
            prov["log_summary"] = summarize_log(log)
        try:
            train_config = read_checkpoint(ckpt).get("train_config")
        except Exception:  # not a readable dict: export_checkpoint says why in one line
            train_config = None
        if args.train_command:
            prov["train_command"] = "\n".join(args.train_command)
        elif isinstance(train_config, dict):
            prov["train_command"] = train_command(train_config)
        from ctrlc_viz.outputs import prepare_output

        prepare_output(out, "OUT")
        prov = export_checkpoint(ckpt, out, fp16=args.fp16, provenance=prov)
    except (TrainError, CheckpointLoadError, OSError, ValueError) as err:
        error(f"ctrlc export-checkpoint: {err}")
        return EXIT_BAD_INPUT
    model, _ = load_model(out)
    size = out.stat().st_size
    print(f"{out}: {size / 2**20:.1f} MiB, {'float16' if args.fp16 else 'float32'} weights from {ckpt} "
          f"(step {prov.get('step')}); loads strictly")
    if not args.no_card:
        import dataclasses

        card = build_card(out, dataclasses.asdict(model.config), prov, sum(t.numel() for t in model.parameters()),
                          "float16" if args.fp16 else "float32")
        for path in write_card(out, card):
            print(f"{path}: model card")
    return EXIT_OK


@command
def add_view(sub) -> None:
    p = sub.add_parser("view", help="serve a saved Rerun recording (.rrd) to the web viewer on 127.0.0.1",
                       description="Serve a recording saved by the apps (label stepper, attention inspector, ctrlc "
                                   "train --rerun) to Rerun's web viewer through the loopback-only proxy of --serve: "
                                   "analytics off, the page's requests to other hosts refused. Prints the URL; "
                                   "Ctrl-C (or SIGTERM) stops.")
    p.add_argument("recording", metavar="FILE.rrd", help="a saved recording")
    p.add_argument("--port", type=int, default=9090, help="the page's port on 127.0.0.1 (default 9090; 0: any free "
                                                         "port; taken: another free one unless --strict-port)")
    p.add_argument("--strict-port", action="store_true", help="fail when --port is taken instead of picking another")
    p.add_argument("--at", metavar="TIMELINE=N", default=None,
                   help="open at this time, paused: e.g. stage=3 (label stepper), layer=0 (attention inspector), "
                        "step=500 (training monitor)")
    p.set_defaults(func=run_view)


def run_view(args) -> int:
    from ctrlc_viz.rerun_sinks import LoopbackViewer, free_port, serve_until_stopped

    path = Path(args.recording)
    if not path.is_file():
        error(f"ctrlc view: {path}: no such recording")
        return EXIT_BAD_INPUT
    open_at = None
    if args.at is not None:
        import re

        m = re.fullmatch(r"\s*([^=\s][^=]*?)\s*=\s*([0-9]{1,18})\s*", args.at, re.ASCII)
        if not m:
            error(f"ctrlc view: --at {args.at}: expected TIMELINE=N with N a whole number >= 0, e.g. stage=3")
            return EXIT_BAD_INPUT
        open_at = (m.group(1), int(m.group(2)))
    with open(path, "rb") as fh:
        if fh.read(4) != b"RRF2":
            error(f"ctrlc view: {path}: not a Rerun recording (.rrd)")
            return EXIT_BAD_INPUT
    try:
        port = free_port(args.port)
    except OSError as err:
        if args.strict_port:
            error(f"ctrlc view: {err}")
            return EXIT_BAD_INPUT
        port = free_port(0)
        error(f"ctrlc view: port {args.port} is in use; serving on {port} instead (--strict-port to fail)")
    try:
        serve_until_stopped(LoopbackViewer(path, web_port=port, open_at=open_at))
    except OSError as err:
        error(f"ctrlc view: {err}")
        return EXIT_BAD_INPUT
    return EXIT_OK


@command
def add_colmap(sub) -> None:
    from . import colmap

    p = sub.add_parser("colmap", help="per-image gravity and focal priors into a COLMAP database",
                       description="Estimate every image of a COLMAP database (or of --image-path, into a new one) and "
                                   "write its focal as the camera's prior focal length and its gravity as a pose "
                                   "prior, in COLMAP's camera frame. Existing priors stay unless --overwrite; EXIF "
                                   "focal wins over estimates. Needs pycolmap: pip install -e '.[colmap]'.")
    colmap.add_arguments(p)
    p.set_defaults(func=run_colmap)


def run_colmap(args) -> int:
    from . import colmap

    return colmap.run(args)


@command
def add_build_benchmark(sub) -> None:
    p = sub.add_parser("build-benchmark", add_help=False, help="perspective benchmark from a panorama folder",
                       description="Same as python -m apps.build_benchmark; see ctrlc build-benchmark --help.")
    p.set_defaults(func=None)  # main() hands the arguments to apps.build_benchmark as they are


# ---------------------------------------------------------------------------------------------
# entry point
# ---------------------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="ctrlc", description="CTRL-C single-image camera calibration")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for add in COMMANDS:
        add(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the ``ctrlc`` command; returns the exit code (0 ok, 2 bad input)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["build-benchmark"]:
        from apps import build_benchmark

        try:
            return int(build_benchmark.main(argv[1:]) or 0)
        except SystemExit as exc:  # its argparse: usage errors exit 2, --help exits 0
            return int(exc.code) if isinstance(exc.code, int) else EXIT_BAD_INPUT
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse: usage errors exit 2, --help exits 0
        return int(exc.code) if isinstance(exc.code, int) else EXIT_BAD_INPUT
    from apps.signals import interrupt_exit_code, stop_signals_as_ctrl_c

    try:
        with stop_signals_as_ctrl_c():  # SIGTERM / SIGHUP end a run as Ctrl-C does (files closed, runs saved)
            return int(args.func(args) or 0)
    except KeyboardInterrupt:
        error("ctrlc: interrupted")
        return interrupt_exit_code()  # 130 for Ctrl-C, 143 for SIGTERM, 129 for SIGHUP
    except BrokenPipeError:  # e.g. `ctrlc calibrate ... --json - | head`
        return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
