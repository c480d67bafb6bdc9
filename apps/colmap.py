"""``ctrlc colmap DATABASE --image-path DIR``: per-image gravity and focal priors into a COLMAP
database, estimated from each image alone (see ``ctrlc_core/colmap``).

An existing database is read, every image estimated, and only then are the priors written, in one
transaction with interrupts held off: a run stopped before the end leaves the database as it
was. A new database is imported into a temporary file beside DATABASE and renamed at the end.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
from pathlib import Path

from .cli import EXIT_BAD_INPUT, EXIT_OK, _setup_calibrator, error


def add_arguments(p) -> None:
    from ctrlc_core.colmap.database import CAMERA_MODES
    from ctrlc_core.model import config_names

    p.add_argument("database", metavar="DATABASE", help="a COLMAP database (.db); created from --image-path when missing")
    p.add_argument("--image-path", required=True, metavar="DIR", help="the image folder the database's names are relative to")
    p.add_argument("--method", choices=("auto", "network", "classical"), default="auto",
                   help="the estimator, as in ctrlc calibrate (default auto)")
    p.add_argument("--checkpoint", metavar="PATH", help="network weights (this project's or an official CTRL-C checkpoint)")
    p.add_argument("--config", choices=config_names(), default=None, help="model architecture of --checkpoint")
    p.add_argument("--camera-mode", choices=CAMERA_MODES, default=None,
                   help="how a NEW database shares cameras (default auto, COLMAP's); an existing database keeps its cameras, "
                        "each camera getting the median focal of its images")
    p.add_argument("--overwrite", action="store_true",
                   help="replace focal and gravity priors already in the database (default: keep them)")
    p.add_argument("--no-exif", action="store_true", help="estimate the focal even where the file's EXIF gives one")
    p.add_argument("--no-rot90", action="store_true",
                   help="estimate every image on its pixel grid as stored, instead of first turning it upright by the "
                        "quarter turns its orientation gives (COLMAP's gravity prior from the EXIF tag, else the tag)")
    p.add_argument("--min-confidence", type=float, default=0.0, metavar="C",
                   help="write no prior for images whose confidence is below C (0..1; default 0: all; a network "
                        "answer's is at most 0.5 unless the file's EXIF gave its focal)")
    p.add_argument("--report", metavar="PATH", help="write one JSON line per image (gravity, roll, focal, confidence, ...)")
    p.add_argument("--dry-run", action="store_true", help="estimate and report; write nothing")
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    p.add_argument("--precision", choices=("fp32", "bf16", "mixed"), default="fp32")
    p.add_argument("--seed", type=int, default=0, help="seed of the line sampling / classical estimator")
    p.add_argument("--max-side", type=int, default=None, metavar="PX", help="estimate on a copy at most this large (default 2048)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _human(prior) -> str:
    g = prior.gravity
    conf = f", confidence {prior.confidence:.2f}" if prior.confidence is not None else ""
    turned = f", estimated turned {90 * prior.rot90} deg ({prior.orientation_source})" if prior.rot90 else ""
    return (f"{prior.name}: gravity ({g[0]:+.3f}, {g[1]:+.3f}, {g[2]:+.3f}), roll {prior.roll_deg:+.1f} deg, pitch "
            f"{prior.pitch_deg:+.1f} deg, focal {prior.focal_px:.1f} px {prior.focal_source} ({prior.method}{conf}{turned})")


def _summary(plan, write, fresh: bool) -> list[str]:
    lines = []
    if write is not None:
        sources = sorted(set(plan.focal_source.values()))
        lines.append(f"focal priors written for {len(write.focal_written)} camera(s) ({', '.join(sources) or 'none'}); "
                     f"gravity priors written for {len(write.gravity_written)} image(s)")
    if fresh and plan.kept_focal:
        lines.append(f"{len(plan.kept_focal)} camera(s) kept the EXIF focal COLMAP's import read as their prior")
    elif plan.kept_focal or plan.kept_gravity:
        lines.append(f"kept the priors already there: focal of {len(plan.kept_focal)} camera(s), gravity of "
                     f"{len(plan.kept_gravity)} image(s) (`overwrite` replaces them)")
    if plan.low_confidence:
        lines.append(f"{len(plan.low_confidence)} image(s) under `min_confidence`: no prior written for them")
    if plan.replace_gravity and not fresh:
        lines.append(f"replaced {len(plan.replace_gravity)} gravity prior(s) that COLMAP's import had set from EXIF "
                     "orientation tags (one of the image axes, not a measurement)")
    for p in plan.sideways:
        lines.append(f"sideways: {p.name}: roll {p.roll_deg:+.0f} deg in the stored image (ComputeRot90FromGravity: "
                     f"{p.colmap_rot90} quarter turn(s) counter-clockwise make it upright; COLMAP's SIFT extraction "
                     "does not turn images already in the database)")
    return lines


def _fsync(path: Path) -> None:
    with open(path, "rb+") as fh:
        os.fsync(fh.fileno())
    fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _image_files(folder: Path) -> int:
    from ctrlc_core.imageio import IMAGE_SUFFIXES

    return sum(1 for p in folder.rglob("*") if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)


def run(args) -> int:
    from tqdm import tqdm

    try:
        from ctrlc_core.colmap import database as D
        from ctrlc_core.colmap.plan import plan_priors

        D.require_pycolmap()
    except ImportError as err:
        error(f"ctrlc colmap: {err}")
        return EXIT_BAD_INPUT
    from .signals import interrupts_deferred

    image_dir, db_path = Path(args.image_path), Path(args.database)
    if not image_dir.is_dir():
        error(f"ctrlc colmap: --image-path {image_dir}: not a folder")
        return EXIT_BAD_INPUT
    if not 0.0 <= args.min_confidence <= 1.0:
        error(f"ctrlc colmap: --min-confidence must lie in [0, 1], got {args.min_confidence}")
        return EXIT_BAD_INPUT
    fresh = not db_path.exists()
    if fresh and not db_path.parent.is_dir():
        error(f"ctrlc colmap: {db_path}: its folder does not exist")
        return EXIT_BAD_INPUT
    if not fresh:
        problem = D.not_a_database(db_path)
        if problem:
            error(f"ctrlc colmap: {db_path}: {problem}")
            return EXIT_BAD_INPUT
    args.focal_px = args.vfov_deg = None
    args.exif, args.refine = not args.no_exif, False
    args.no_exif_prior = args.no_exif  # --no-exif: the EXIF steers no estimate, not even as the FoV prior
    calibrator = _setup_calibrator(args)
    if calibrator is None:
        return EXIT_BAD_INPUT
    report = None
    if args.report:
        from ctrlc_viz.outputs import prepare_output

        try:
            prepare_output(args.report, "--report")
            report = open(args.report, "w", encoding="utf-8")
        except OSError as err:
            error(f"ctrlc colmap: cannot write {args.report}: {err.strerror or err}")
            return EXIT_BAD_INPUT
    scratch = tempfile.TemporaryDirectory(prefix="ctrlc-colmap-")
    work = db_path
    try:
        if fresh:  # built beside the target, renamed at the end: an interrupted run leaves nothing
            fd, name = tempfile.mkstemp(prefix=f".{db_path.name}.", suffix=".partial", dir=db_path.parent)
            os.close(fd)
            os.unlink(name)
            work = Path(name)
            D.import_images(work, image_dir, args.camera_mode or "auto")
        else:
            if args.camera_mode is not None:
                error(f"ctrlc colmap: {db_path} exists: its cameras are kept (--camera-mode applies to a new database)")
            if args.dry_run:  # pycolmap's open changes a database (its schema, WAL): read a copy
                work = D.copy_database(db_path, scratch.name)
        try:
            images = D.read_images(work)
        except Exception as err:
            error(f"ctrlc colmap: {db_path}: not a readable COLMAP database ({type(err).__name__}: {err})")
            return EXIT_BAD_INPUT
        if not images:
            error(f"ctrlc colmap: {db_path}: no images" + (f" imported from {image_dir}" if fresh else ""))
            return EXIT_BAD_INPUT
        skipped = _image_files(image_dir) - len(images) if fresh else 0
        if skipped > 0:
            error(f"ctrlc colmap: {skipped} image file(s) under {image_dir} were not "
                  "imported (COLMAP's reader skipped them, e.g. a size that differs within one camera)")
        bar = tqdm(total=len(images), desc="colmap priors", unit="img", disable=args.no_progress or len(images) < 2,
                   file=sys.stderr)

        def progress(prior) -> None:
            bar.update(1)
            if prior.error:
                error(f"ctrlc colmap: {prior.error}")

        try:
            plan = plan_priors(images, image_dir, calibrator, overwrite=args.overwrite, min_confidence=args.min_confidence,
                               fresh=fresh, use_orientation=not args.no_rot90, exif=not args.no_exif, progress=progress)
        finally:
            bar.close()
        stdout_open = True
        for prior in plan.priors:  # the final priors (a shared camera's focal applied)
            if prior.ok and stdout_open:
                try:
                    tqdm.write(_human(prior), file=sys.stdout)
                except BrokenPipeError:  # e.g. `| head`: the database is still written
                    stdout_open = False
            if report is not None:
                report.write(json.dumps(prior.to_json_dict(), allow_nan=False) + "\n")
        if report is not None:
            report.flush()
        write = None
        if not args.dry_run:
            locked = D.write_blocked(work)
            if locked:
                error(f"ctrlc colmap: {db_path}: cannot write now ({locked}); nothing written")
                return EXIT_BAD_INPUT
            try:
                with interrupts_deferred():
                    write = D.write_priors(work, plan.gravity, plan.focal,
                                           overwrite_focal=args.overwrite or (fresh and args.no_exif),
                                           overwrite_gravity=args.overwrite or fresh, replace_gravity=plan.replace_gravity)
                    if fresh:
                        _fsync(work)
                        os.replace(work, db_path)
            except (RuntimeError, ValueError, OSError) as err:
                error(f"ctrlc colmap: {db_path}: writing failed ({type(err).__name__}: {' '.join(str(err).split())})")
                return EXIT_BAD_INPUT
        for line in _summary(plan, write, fresh):
            error(f"ctrlc colmap: {line}")
        if args.dry_run:
            error(f"ctrlc colmap: --dry-run: nothing written ({len(plan.gravity)} gravity and {len(plan.focal)} focal "
                  "prior(s) would be)")
        if plan.failed:
            error(f"ctrlc colmap: {len(plan.failed)} of {len(images)} image(s) failed: no prior written for them")
            return EXIT_BAD_INPUT
        return EXIT_OK
    finally:
        if report is not None:
            report.close()
        if fresh and work != db_path:  # a new database that did not reach the end
            for leftover in (work, Path(f"{work}-wal"), Path(f"{work}-shm")):
                leftover.unlink(missing_ok=True)
        scratch.cleanup()
