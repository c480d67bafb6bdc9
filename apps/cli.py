"""The ``ctrlc`` command.

    ctrlc calibrate IMAGE... [--checkpoint PATH] [--config NAME] [--method network|classical]
                             [--json PATH|-] [--overlay DIR] [--device cpu|cuda] [--precision fp32|bf16]
    ctrlc evaluate DATA [--format auto|yud|official|hlw|ecd] [--method ...] [--checkpoint PATH] [--json PATH]
    ctrlc build-benchmark PANO_DIR OUT_DIR [options of apps.build_benchmark]

IMAGE may be a file, a folder (its images, not recursive) or a quoted glob. Results go to stdout
(one line per image) or, with ``--json``, to a JSON Lines file written and flushed image by
image (``-`` = stdout; a failed image gives an ``{"image", "error"}`` line). Bad images get a
one-line error on stderr, the batch continues, and the exit code is 2 if any image failed.

Adding a subcommand is one function decorated with ``@command`` that adds its parser and sets
``func`` (see ``add_calibrate``).
"""

from __future__ import annotations

import argparse
import glob
import json
import sys
from collections.abc import Callable
from pathlib import Path

from ctrlc_core.data.formats import IMAGE_SUFFIXES

EXIT_OK = 0
EXIT_BAD_INPUT = 2

COMMANDS: list[Callable[[argparse._SubParsersAction], None]] = []


def command(add_parser: Callable) -> Callable:
    """Register a function ``add(subparsers)`` that adds one subcommand (and sets ``func``)."""
    COMMANDS.append(add_parser)
    return add_parser


def error(msg: str) -> None:
    """One line on stderr (without breaking a progress bar)."""
    msg = " ".join(str(msg).split())
    try:
        from tqdm import tqdm

        tqdm.write(msg, file=sys.stderr)
    except Exception:  # pragma: no cover
        print(msg, file=sys.stderr)


# ---------------------------------------------------------------------------------------------
# calibrate
# ---------------------------------------------------------------------------------------------


def expand_inputs(args: list[str]) -> list[tuple[str, str | None]]:
    """Files, folders and globs -> ``[(path, error or None)]`` in order. A folder gives its image
    files (sorted, not recursive); a glob that matches nothing, or an empty folder, gives an
    error entry; a missing file is kept (it fails with 'file not found')."""
    out: list[tuple[str, str | None]] = []
    for a in args:
        p = Path(a)
        if p.is_dir():
            files = sorted(f for f in p.iterdir() if f.is_file() and f.suffix.lower() in IMAGE_SUFFIXES)
            if not files:
                out.append((a, f"{a}: no image files in this folder"))
            out.extend((str(f), None) for f in files)
        elif not p.exists() and glob.has_magic(a):
            matches = sorted(glob.glob(a))
            if not matches:
                out.append((a, f"{a}: no files match"))
            out.extend((m, None) for m in matches if not Path(m).is_dir())
        else:
            out.append((a, None))
    return out


def _overlay_path(folder: Path, image: str, used: set[str]) -> Path:
    stem = Path(image).stem or "image"
    name, k = f"{stem}.png", 2
    while name in used:
        name, k = f"{stem}_{k}.png", k + 1
    used.add(name)
    return folder / name


def _human(cal) -> str:
    status = cal.extras.get("classical_status")
    note = f", {status}: see the JSON's classical_* fields" if status not in (None, "ok") else ""
    return (f"{cal.image}: pitch {cal.pitch_deg:+.2f} deg, roll {cal.roll_deg:+.2f} deg, "
            f"vfov {cal.vfov_deg:.2f} deg, focal {cal.focal_px:.1f} px ({cal.method}{note})")


@command
def add_calibrate(sub) -> None:
    from ctrlc_core.model import config_names

    p = sub.add_parser("calibrate", help="pitch, roll, FoV and horizon of images",
                       description="Calibrate images: pitch, roll, vertical FoV, horizon and zenith VP.")
    p.add_argument("images", nargs="+", metavar="IMAGE", help="image files, folders or quoted globs")
    p.add_argument("--checkpoint", metavar="PATH", help="trained weights (this project's or an official CTRL-C checkpoint)")
    p.add_argument("--config", choices=config_names(), default=None,
                   help="model architecture (default: from the checkpoint, else paper)")
    p.add_argument("--method", choices=("network", "classical"), default=None,
                   help="default: network with --checkpoint, classical without")
    p.add_argument("--json", metavar="PATH", help="write JSON Lines (one object per image; - for stdout)")
    p.add_argument("--lines", action="store_true", help="include per-line segments, scores and labels in the JSON")
    p.add_argument("--overlay", metavar="DIR", help="write one PNG overlay per image into DIR")
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    p.add_argument("--precision", choices=("fp32", "bf16", "mixed"), default="fp32",
                   help="network only. bf16: the fast path (bf16 backbone, feed-forward and attention "
                        "products); mixed: bf16 backbone, float32 transformer (closer to fp32, slower)")
    p.add_argument("--batch-size", type=int, default=1, metavar="N", help="images per network forward (default 1)")
    p.add_argument("--seed", type=int, default=0, help="seed of the line sampling / classical estimator")
    p.add_argument("--max-side", type=int, default=None, metavar="PX",
                   help="process images larger than this on a downscaled copy (default 2048)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run_calibrate)


def _setup_calibrator(args):
    """-> (method, Calibrator or None for the classical method, PreprocessOptions), or None after
    a one-line error."""
    from ctrlc_core import calibrate as C

    if args.max_side is not None and args.max_side < C.MIN_SIDE_PX:
        error(f"ctrlc {args.command}: --max-side must be at least {C.MIN_SIDE_PX}")
        return None

    method = args.method
    if method == "network" and not args.checkpoint:
        error(f"ctrlc {args.command}: --method network needs --checkpoint PATH (no trained weights are bundled)")
        return None
    if not args.checkpoint:
        method = "classical"
        error(f"ctrlc {args.command}: no trained weights given (--checkpoint); using the classical line-based estimator")
    elif method is None:
        method = "network"
    if method == "classical":
        if not C.classical_available():
            error(f"ctrlc {args.command}: the classical estimator (ctrlc_core.classical) is not available")
            return None
        if args.checkpoint:
            error(f"ctrlc {args.command}: --method classical: ignoring --checkpoint {args.checkpoint}")
        ignored = [f"--{k} {getattr(args, k)}" for k, default in (("device", "cpu"), ("precision", "fp32"))
                   if getattr(args, k, default) != default]
        if ignored:
            error(f"ctrlc {args.command}: {' and '.join(ignored)} apply to the network only; ignored by the classical estimator")
        return method, None, C.PreprocessOptions(seed=args.seed, max_side=args.max_side or C.MAX_SIDE_PX)
    if args.device == "cuda":
        import torch

        if not torch.cuda.is_available():
            error(f"ctrlc {args.command}: --device cuda requested but CUDA is not available")
            return None
    try:
        model, _ = C.load_model(args.checkpoint, args.config)
        opts = C.PreprocessOptions(seed=args.seed, max_side=args.max_side or C.MAX_SIDE_PX,
                                   num_lines=model.config.max_lines)
        cal = C.Calibrator(model, device=args.device, precision=args.precision, checkpoint=args.checkpoint,
                           options=opts, copy_model=False)
    except C.CheckpointLoadError as err:
        error(f"ctrlc {args.command}: {err}")
        return None
    return method, cal, cal.options


def _open_output(path: str | None, command_name: str):
    """``--json`` target: None, stdout for ``-``, or a new file; False after a one-line error."""
    if not path:
        return None
    if path == "-":
        return sys.stdout
    try:
        return open(path, "w", encoding="utf-8")
    except OSError as err:
        error(f"ctrlc {command_name}: cannot write {path}: {err.strerror or err}")
        return False


def run_calibrate(args) -> int:
    from tqdm import tqdm

    from ctrlc_core import calibrate as C

    if args.batch_size < 1:
        error("ctrlc calibrate: --batch-size must be at least 1")
        return EXIT_BAD_INPUT
    setup = _setup_calibrator(args)
    if setup is None:
        return EXIT_BAD_INPUT
    method, calibrator, options = setup
    max_side = options.max_side

    overlay_dir = None
    if args.overlay:
        overlay_dir = Path(args.overlay)
        try:
            overlay_dir.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            error(f"ctrlc calibrate: cannot create overlay folder {overlay_dir}: {err.strerror or err}")
            return EXIT_BAD_INPUT
    out = _open_output(args.json, "calibrate")
    if out is False:
        return EXIT_BAD_INPUT

    inputs = expand_inputs(args.images)
    failed = done = 0
    used_names: set[str] = set()

    def emit(obj: dict) -> None:
        if out is not None:
            out.write(json.dumps(obj, allow_nan=False) + "\n")
            out.flush()

    def fail(path: str, msg: str) -> None:
        nonlocal failed
        failed += 1
        error(f"ctrlc calibrate: {msg}")
        emit({"image": path, "error": msg})

    def finish(loaded, cal) -> None:
        """One JSON line per image; an overlay that cannot be written is an error of that image,
        reported in the same line, which keeps the calibration."""
        nonlocal done, failed
        cal.image = loaded.path
        record = cal.to_json_dict(include_lines=args.lines)
        if overlay_dir is not None:
            from ctrlc_viz.calibration import save_calibration_overlay

            target = _overlay_path(overlay_dir, loaded.path, used_names)
            try:
                save_calibration_overlay(target, loaded.rgb, cal)
            except OSError as err:
                record["error"] = f"{loaded.path}: cannot write overlay {target}: {err}"
        emit(record)
        if out is not sys.stdout:
            tqdm.write(_human(cal), file=sys.stdout)
        if "error" in record:
            failed += 1
            error(f"ctrlc calibrate: {record['error']}")
        else:
            done += 1

    # (loaded, prepared) waiting for a batched forward, or (path, error message) of an input that
    # failed meanwhile: flushed in input order, so the JSON lines follow the inputs.
    pending: list = []

    def fail_in_order(path: str, msg: str) -> None:
        if pending:
            pending.append((path, msg))
        else:
            fail(path, msg)

    def flush_batch() -> None:
        if not pending:
            return
        batch = [p for _, p in pending if not isinstance(p, str)]
        try:
            cals = iter(calibrator.calibrate_prepared(batch))
            problem = None
        except Exception as err:  # one failing batch must not stop the run
            problem = f"network failed: {type(err).__name__}: {err}"
        for item, p in pending:
            if isinstance(p, str):
                fail(item, p)
            elif problem:
                fail(item.path, f"{item.path}: {problem}")
            else:
                finish(item, next(cals))
        pending.clear()

    try:
        bar = tqdm(inputs, desc="calibrate", unit="img", disable=args.no_progress or len(inputs) < 2, file=sys.stderr)
        for path, problem in bar:
            if problem:
                fail_in_order(path, problem)
                continue
            try:
                loaded = C.load_image(path, max_side)
                if method == "classical":
                    finish(loaded, C.classical_calibrate(loaded, seed=args.seed, options=options))
                else:
                    pending.append((loaded, calibrator.prepare(loaded)))
                    if sum(not isinstance(p, str) for _, p in pending) >= args.batch_size:
                        flush_batch()
            except C.ImageError as err:
                fail_in_order(path, str(err))
            except MemoryError:
                fail_in_order(path, f"{path}: out of memory")
            except Exception as err:  # keep going past any single bad image
                fail_in_order(path, f"{path}: {type(err).__name__}: {err}")
        flush_batch()
    finally:
        if out is not None and out is not sys.stdout:
            out.close()
    if len(inputs) > 1 or failed:
        error(f"ctrlc calibrate: {done} image(s) calibrated, {failed} failed")
    return EXIT_BAD_INPUT if failed else EXIT_OK


# ---------------------------------------------------------------------------------------------
# evaluate
# ---------------------------------------------------------------------------------------------

DATA_FORMATS = ("auto", "yud", "official", "hlw", "ecd")


@command
def add_evaluate(sub) -> None:
    from ctrlc_core.model import config_names

    p = sub.add_parser("evaluate", help="score a method on a dataset with ground truth",
                       description="Run the network or the classical estimator over a dataset and report the "
                                   "paper's metrics (horizon AUC, up/pitch/roll/FoV errors, AUC@1/5/10 deg), "
                                   "using only the ground truth the dataset has.")
    p.add_argument("data", metavar="DATA", help="York Urban gt.csv or .mat root, an official GSV/SUN360 list, "
                                              "an HLW csv, or an ECD folder")
    p.add_argument("--format", choices=DATA_FORMATS, default="auto")
    p.add_argument("--root", metavar="DIR", help="folder the paths of an official list or HLW csv are relative to")
    p.add_argument("--method", choices=("network", "classical"), default=None,
                   help="default: network with --checkpoint, classical without")
    p.add_argument("--checkpoint", metavar="PATH")
    p.add_argument("--config", choices=config_names(), default=None)
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    p.add_argument("--precision", choices=("fp32", "bf16", "mixed"), default="fp32")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-side", type=int, default=None, metavar="PX")
    p.add_argument("--limit", type=int, default=None, metavar="N", help="only the first N images")
    p.add_argument("--json", metavar="PATH", help="per-image errors as JSON Lines, then a summary line")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=run_evaluate)


def _detect_format(path: Path) -> str:
    if path.is_dir():
        if (path / "cameraParameters.mat").exists():
            return "yud"
        if any(path.glob("*hor.mat")):
            return "ecd"
        raise ValueError(f"{path}: a folder that is neither York Urban (.mat layout) nor ECD")
    with open(path, newline="") as fh:
        first = fh.readline()
    if first.startswith("name,index,width"):
        return "yud"
    n = len(first.rstrip("\n").split(","))
    if n >= 10:
        return "official"
    if n == 5:
        return "hlw"
    raise ValueError(f"{path}: cannot tell the format from its first line; pass --format")


def _evaluation_records(args):
    """-> list of (EvalRecord or None, ImageRecord or None): York Urban gives EvalRecords with the
    true intrinsics directly; other formats give ImageRecords converted once each image is read."""
    from ctrlc_core.data import formats as F
    from ctrlc_core.evaluate import records_from_york_urban

    path = Path(args.data)
    if not path.exists():
        raise ValueError(f"{path}: not found")
    fmt = _detect_format(path) if args.format == "auto" else args.format
    if fmt == "yud":
        yud = F.read_york_urban_csv(path) if path.suffix == ".csv" else F.read_york_urban_mat(path)
        return fmt, [(r, None) for r in records_from_york_urban(yud)]
    if fmt == "official":
        recs = F.load_official_list(path, root=args.root, image_size=None)
    elif fmt == "hlw":
        recs = F.load_hlw(path, image_root=args.root)
    else:
        recs = F.load_ecd(path)
    return fmt, [(None, r) for r in recs]


def run_evaluate(args) -> int:
    from tqdm import tqdm

    from ctrlc_core import calibrate as C
    from ctrlc_core.data.formats import DatasetFormatError
    from ctrlc_core.evaluate import evaluate_predictions, record_from_image_record

    try:
        fmt, items = _evaluation_records(args)
    except (ValueError, OSError, DatasetFormatError) as err:
        error(f"ctrlc evaluate: {err}")
        return EXIT_BAD_INPUT
    if args.limit is not None:
        items = items[: max(0, args.limit)]
    if not items:
        error(f"ctrlc evaluate: no images in {args.data}")
        return EXIT_BAD_INPUT
    setup = _setup_calibrator(args)
    if setup is None:
        return EXIT_BAD_INPUT
    method, calibrator, options = setup

    out = _open_output(args.json, "evaluate")
    if out is False:
        return EXIT_BAD_INPUT
    preds, records, times, failed = [], [], [], 0
    import time

    try:
        for ev, rec in tqdm(items, desc=f"evaluate {method}", unit="img", disable=args.no_progress, file=sys.stderr):
            path = str(ev.image_path if ev is not None else rec.image_path)
            try:
                loaded = C.load_image(path, options.max_side)
                if ev is None:
                    ev = record_from_image_record(rec.with_size(loaded.width, loaded.height))
                t = time.perf_counter()
                cal = (C.classical_calibrate(loaded, seed=args.seed, options=options) if method == "classical"
                       else calibrator.calibrate(loaded))
                times.append(time.perf_counter() - t)
            except (C.ImageError, ValueError, OSError) as err:
                failed += 1
                error(f"ctrlc evaluate: {err}")
                continue
            cal.status = cal.extras.get("classical_status", "ok")  # the network has no fallback status
            preds.append(cal)
            records.append(ev)
        result = evaluate_predictions(preds, records, times) if preds else None
        if out is not None and result is not None:
            for row in result.rows:
                out.write(json.dumps(_json_ready(row), allow_nan=False) + "\n")
            out.write(json.dumps(_json_ready({"summary": result.summary, "method": method, "format": fmt,
                                              "checkpoint": args.checkpoint, "failed": failed}), allow_nan=False) + "\n")
            out.flush()
    finally:
        if out is not None and out is not sys.stdout:
            out.close()
    if result is None:
        error("ctrlc evaluate: no image could be evaluated")
        return EXIT_BAD_INPUT
    _print_summary(result.summary, method, fmt, len(items), failed)
    return EXIT_BAD_INPUT if failed else EXIT_OK


def _json_ready(obj):
    """NaN -> None (strict JSON), numpy scalars -> Python, recursively."""
    if isinstance(obj, dict):
        return {str(k): _json_ready(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_ready(v) for v in obj]
    if hasattr(obj, "item"):
        obj = obj.item()
    if isinstance(obj, float) and obj != obj:
        return None
    return obj


def _print_summary(s: dict, method: str, fmt: str, n_items: int, failed: int) -> None:
    import numpy as np

    def mm(key: str) -> str:
        v = s[key]
        return "n/a" if not np.isfinite(v["median"]) else f"mean {v['mean']:.2f}, median {v['median']:.2f}"

    print(f"method: {method}, data: {fmt}, images: {s['n']} scored, {failed} failed of {n_items}")
    if np.isfinite(s["horizon_auc"]):
        lo, hi = s["horizon_auc_interval"]
        interval = f" (95% bootstrap over the images: {lo * 100:.1f} to {hi * 100:.1f}%)" if np.isfinite(lo) else ""
        print(f"horizon AUC: {s['horizon_auc'] * 100:.2f}%{interval}   horizon error (/H): {mm('horizon_error')}")
    for key, name in (("up_error_deg", "up"), ("zenith_error_deg", "zenith"), ("pitch_error_deg", "pitch"),
                      ("roll_error_deg", "roll"), ("fov_error_deg", "FoV")):
        if np.isfinite(s[key]["median"]):
            auc = s.get(key.replace("_error_deg", "_auc")) or {}
            auc_txt = ("   AUC@1/5/10: " + " / ".join(f"{v * 100:.1f}" for v in auc.values())) if auc else ""
            print(f"{name} error (deg): {mm(key)}{auc_txt}")
    print(f"time per image: median {s['time_s']['median'] * 1e3:.1f} ms   status: {s['status']}")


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
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        error("ctrlc: interrupted")
        return 130
    except BrokenPipeError:  # e.g. `ctrlc calibrate ... --json - | head`
        return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
