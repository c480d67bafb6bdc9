"""Build a GSV/SUN360-style benchmark (official CSV lists) from equirectangular panoramas.

    python -m apps.build_benchmark PANO_DIR OUT_DIR [--protocol gsv|sun360] [--crops-per-pano N]
        [--size W H] [--split 0.8 0.1 0.1] [--seed S] [--write-lines] [--param-list CSV]

Panoramas that cannot be used (unreadable, truncated, not 2:1) are reported and skipped; a
count is printed at the end. Exit code: 0; 2 for bad input, including a skipped panorama (the
others are still built); 1 when no crop could be made. See
``ctrlc_core/data/benchmark_builder.py`` and docs/DATA.md.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tqdm import tqdm

from ctrlc_core.data import benchmark_builder as B
from ctrlc_core.data.formats import DatasetFormatError


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit code 2
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        sys.exit(2)


def parse_args(argv=None) -> argparse.Namespace:
    p = _Parser(prog="build_benchmark", description=__doc__.splitlines()[0])
    p.add_argument("pano_dir", type=Path, metavar="PANO_DIR", help="folder of 2:1 equirectangular panoramas")
    p.add_argument("out_dir", type=Path, metavar="OUT_DIR", help="output folder (images, CSV lists, build_report.json)")
    p.add_argument("--protocol", choices=sorted(B.PROTOCOLS), default="gsv", help="sampling ranges: gsv FoV 40-80°, sun360 FoV 40-90°")
    p.add_argument("--crops-per-pano", type=int, default=10, metavar="N")
    p.add_argument("--size", type=int, nargs=2, default=(640, 640), metavar=("W", "H"), help="crop size in pixels")
    p.add_argument("--split", type=float, nargs=3, default=(0.8, 0.1, 0.1), metavar=("TRAIN", "VAL", "TEST"),
                   help="fractions of PANORAMAS per split (crops of one panorama stay together)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--write-lines", action="store_true", help="also write LSD line files (official format)")
    p.add_argument("--param-list", type=Path, metavar="CSV", help="draw (FoV, pitch, roll) from an official list such as gsv_test_20210313.csv")
    p.add_argument("--max-tries", type=int, default=5, help="views drawn per crop before giving up when no two pseudo VPs are found")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    args = p.parse_args(argv)
    if not args.pano_dir.is_dir():
        p.error(f"PANO_DIR is not a folder: {args.pano_dir}")
    if args.crops_per_pano < 1:
        p.error(f"--crops-per-pano must be at least 1, got {args.crops_per_pano}")
    if min(args.size) < 16 or max(args.size) > 8192:
        p.error(f"--size must be between 16 and 8192 pixels, got {args.size[0]} {args.size[1]}")
    if min(args.split) < 0 or abs(sum(args.split) - 1.0) > 1e-6:
        p.error(f"--split needs three non-negative fractions that sum to 1, got {' '.join(map(str, args.split))}")
    if args.max_tries < 1:
        p.error(f"--max-tries must be at least 1, got {args.max_tries}")
    if args.param_list is not None and not args.param_list.is_file():
        p.error(f"--param-list file not found: {args.param_list}")
    if args.out_dir.exists() and not args.out_dir.is_dir():
        p.error(f"OUT_DIR exists and is not a folder: {args.out_dir}")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    if not B.list_panoramas(args.pano_dir):
        sys.stderr.write(f"build_benchmark: error: no images in {args.pano_dir}\n")
        return 2
    bars: dict = {}
    reported: set = set()

    def progress(stage: str, done: int, total: int, report: B.BuildReport) -> None:
        for path, reason in report.skipped:
            if path not in reported:
                reported.add(path)
                tqdm.write(f"skipped {path}: {reason}", file=sys.stderr)
        if args.quiet:
            return
        if stage not in bars:
            desc = "checking panoramas" if stage == "check" else f"{args.protocol} crops"
            bars[stage] = tqdm(total=total, desc=desc, unit="pano", file=sys.stderr)
        bar = bars[stage]
        bar.update(done - bar.n)
        if stage == "crop":
            bar.set_postfix(crops=report.crops, skipped=len(report.skipped))
        if done == total:
            bar.close()

    from ctrlc_viz.outputs import prepare_folder

    try:
        prepare_folder(args.out_dir, "OUT_DIR")
        report = B.build_benchmark(args.pano_dir, args.out_dir, args.protocol, args.crops_per_pano, tuple(args.size),
                                   tuple(args.split), args.seed, args.write_lines, args.param_list, args.max_tries,
                                   progress=progress)
    except (DatasetFormatError, ValueError, OSError) as err:
        sys.stderr.write(f"build_benchmark: error: {err}\n")
        return 2
    finally:
        for bar in bars.values():
            bar.close()
    used = len(report.panoramas)
    print(f"wrote {report.crops} crops from {used} panoramas to {report.out_dir} "
          f"(train {report.rows['train']}, val {report.rows['val']}, test {report.rows['test']})")
    print(f"skipped {len(report.skipped)} panoramas; gave up {report.rejected_views} views without two pseudo VPs")
    for path, reason in report.skipped:
        print(f"  skipped {path}: {reason}")
    if not report.crops:
        return 1  # nothing written: the run failed, whatever was skipped
    return 2 if report.skipped else 0


if __name__ == "__main__":
    sys.exit(main())
