"""Compare settings of the classical estimator (``ClassicalParams``) on the project's own data,
each against the defaults on the same images.

    .venv/bin/python bench/tune_classical.py [--variant "focal_choice_sigma_log=None" ...]
        [--crops-per-pano 4] [--check-crops-per-pano 6] [--cache out/tune_classical/segments.pkl]

Sets (LSD segments detected once and cached; the estimator alone then takes seconds per variant):

- York Urban train, 51 images, horizon definition (a);
- tuning crops: ``--crops-per-pano`` random-camera crops (640x480, GSV protocol: FoV 40-80°,
  pitch -30..40°, roll ±20°) of every shared panorama except the 15 that validate the shipped
  network (its model card's held-out list);
- check crops: ``--check-crops-per-pano`` crops of those 15, kept out of any tuning.

A variant is ``name=value[,name=value...]`` (values parsed as Python literals: ``None``, ``0.5``,
``(35.0, 85.0)``). Per set: horizon AUC with its 95% bootstrap interval, the change from the
defaults with the paired bootstrap interval (``metrics.horizon_auc_change_interval``), and the
share of answers per status. Markdown to stdout, machine and date above it.
"""

from __future__ import annotations

import argparse
import ast
import datetime
import pickle
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

from _common import machine, manifest_rows, shared_data_dir, shipped_held_out  # noqa: E402

from ctrlc_core import classical as C  # noqa: E402
from ctrlc_core import lines as L  # noqa: E402
from ctrlc_core import metrics as M  # noqa: E402
from ctrlc_core.report import confidence_line  # noqa: E402

SETS = ("York Urban train", "tuning crops", "check crops")


def build_cache(shared: Path, per_pano: int, check_per_pano: int) -> list[dict]:
    """Segments and truth of every image of the three sets (what the estimator needs)."""
    from tqdm import tqdm

    from ctrlc_core.imageio import as_loaded_image
    from ctrlc_core.data.formats import load_records
    from ctrlc_core.data.records import load_panorama, loaded_record, panorama_crop_record
    from ctrlc_core.data.splits import PROTOCOLS, sample_view
    from ctrlc_core.preprocess import PreprocessOptions, detect_segments

    options = PreprocessOptions()
    out = []

    def add(group: str, name: str, image, rec):
        loaded = as_loaded_image(image, options.max_side)
        out.append({"group": group, "name": name, "width": loaded.width, "height": loaded.height,
                    "segments_px": detect_segments(loaded, options), "horizon": np.asarray(rec.horizon, np.float64)})

    _, recs = load_records(shared / "yud_train" / "gt.csv")
    for rec in tqdm(recs, desc="York Urban train"):
        rec = loaded_record(rec)
        add(SETS[0], rec.name, rec.image, rec)
    held = shipped_held_out()
    rows = manifest_rows(shared / "panoramas")
    for k, row in enumerate(tqdm(rows, desc="panorama crops")):
        pano = load_panorama(shared / "panoramas" / row["file"])
        rng = np.random.default_rng([7, k])
        group, n = (SETS[2], check_per_pano) if row["file"] in held else (SETS[1], per_pano)
        for j in range(n):
            fov, pitch, roll, yaw = sample_view(rng, PROTOCOLS["gsv"])
            rec = panorama_crop_record(pano, (640, 480), *np.radians([fov, pitch, roll]), yaw, f"{row['file']}#{j}")
            add(group, rec.name, rec.image, rec)
    return out


def parse_variant(text: str) -> dict:
    """``name=value[,name=value...]`` -> keyword arguments of ``ClassicalParams.replace``, read as
    the keywords of a Python call (values are literals); each value must have the type of the
    field's default (an int where a float is expected, None where the field allows it)."""
    fields = C.ClassicalParams.__dataclass_fields__
    try:
        call = ast.parse(f"f({text})", mode="eval").body
    except SyntaxError:
        call = None
    if call is None or call.args or not call.keywords or any(k.arg is None for k in call.keywords):
        raise ValueError(f"{text!r}: expected name=value[,name=value...]")
    kw = {}
    for k in call.keywords:
        if k.arg not in fields:
            raise ValueError(f"{k.arg!r}: not a ClassicalParams field")
        try:
            parsed = ast.literal_eval(k.value)
        except ValueError:
            raise ValueError(f"{k.arg}={ast.unparse(k.value)}: not a Python literal") from None
        default = getattr(C.DEFAULT_PARAMS, k.arg)
        if isinstance(default, tuple):
            allowed = (tuple,)
        elif isinstance(default, float) or (default is None and "float" in str(fields[k.arg].type)):
            allowed = (int, float)
        else:
            allowed = (type(default),)
        if not (isinstance(parsed, allowed) or (parsed is None and "None" in str(fields[k.arg].type))) or isinstance(parsed, bool) != isinstance(default, bool):
            raise ValueError(f"{k.arg}={ast.unparse(k.value)}: {k.arg} takes a {fields[k.arg].type}")
        kw[k.arg] = parsed
    return kw


def answer_errors(cache: list[dict], params: C.ClassicalParams) -> dict:
    """Per set: (horizon errors (N,), statuses (N,), confidences (N,))."""
    out = {s: ([], [], []) for s in SETS}
    for row in cache:
        est = C.estimate_from_lines(L.LineSet.from_segments_px(row["segments_px"], row["width"], row["height"]),
                                    seed=0, params=params)
        out[row["group"]][0].append(float(M.horizon_errors(np.asarray(est.horizon), row["horizon"], row["width"], row["height"])[0]))
        out[row["group"]][1].append(est.status)
        out[row["group"]][2].append(est.confidence)
    return {s: tuple(np.asarray(x) for x in cols) for s, cols in out.items()}


def demo_lines() -> L.LineSet:
    """The segments of the embedded demo scene (a real run of every step of the estimator)."""
    from ctrlc_core.data.records import demo_record

    return L.extract_lines(demo_record()[0].image)


def command_line(args) -> str:
    """The options of this run, as they would be typed."""
    out = [f'--variant "{v}"' for v in args.variant]
    if args.crops_per_pano != 4:
        out.append(f"--crops-per-pano {args.crops_per_pano}")
    if args.check_crops_per_pano != 6:
        out.append(f"--check-crops-per-pano {args.check_crops_per_pano}")
    return " ".join(out)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--variant", action="append", default=[], help="name=value[,name=value]: ClassicalParams to compare")
    ap.add_argument("--crops-per-pano", type=int, default=4)
    ap.add_argument("--check-crops-per-pano", type=int, default=6)
    ap.add_argument("--cache", type=Path, default=REPO / "out" / "tune_classical" / "segments.pkl")
    args = ap.parse_args()
    if args.crops_per_pano < 1 or args.check_crops_per_pano < 1:
        print("tune_classical: --crops-per-pano and --check-crops-per-pano must be at least 1", file=sys.stderr)
        return 2
    try:
        variants = [(v, parse_variant(v)) for v in args.variant]
        demo = demo_lines()
        for _, kw in variants:  # every step of the estimator reads its parameters here
            C.estimate_from_lines(demo, params=C.DEFAULT_PARAMS.replace(**kw))
    except Exception as err:  # noqa: BLE001 - any bad value: one line, exit 2
        print(f"tune_classical: --variant: {err}", file=sys.stderr)
        return 2
    shared = shared_data_dir()
    if not (shared / "panoramas" / "MANIFEST.tsv").is_file() or not (shared / "yud_train" / "gt.csv").is_file():
        print(f"tune_classical: {shared}: no shared data (panoramas/MANIFEST.tsv, yud_train/gt.csv)", file=sys.stderr)
        return 2
    from ctrlc_core.preprocess import PreprocessOptions

    data_files = [shared / "panoramas" / "MANIFEST.tsv", shared / "yud_train" / "gt.csv"]
    key = {"crops_per_pano": args.crops_per_pano, "check_crops_per_pano": args.check_crops_per_pano, "shared": str(shared),
           "options": repr(PreprocessOptions()), "data": [(str(f), f.stat().st_size, f.stat().st_mtime_ns) for f in data_files],
           "code": (REPO / "ctrlc_core" / "data" / "splits.py").read_text()}  # the crop sampler
    cache = None
    if args.cache.is_file():
        try:
            stored = pickle.loads(args.cache.read_bytes())
            cache = stored["rows"] if stored.get("key") == key else None
        except Exception:  # a stale or damaged cache is rebuilt
            cache = None
    if cache is None:
        cache = build_cache(shared, args.crops_per_pano, args.check_crops_per_pano)
        args.cache.parent.mkdir(parents=True, exist_ok=True)
        args.cache.write_bytes(pickle.dumps({"key": key, "rows": cache}))
    base = answer_errors(cache, C.DEFAULT_PARAMS)
    print(f"{machine()}, {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC; "
          f"`.venv/bin/python bench/tune_classical.py {command_line(args)}`\n")
    print("| settings | " + " | ".join(f"{s} ({len(base[s][0])}): AUC % [95% CI] | change [paired 95% CI]" for s in SETS) + " |")
    print("|---|" + "---|---|" * len(SETS))
    for label, kw in [("defaults", {})] + variants:
        res = base if not kw else answer_errors(cache, C.DEFAULT_PARAMS.replace(**kw))
        cells = []
        for s in SETS:
            e = res[s][0]
            lo, hi = M.horizon_auc_interval(e)
            d, dlo, dhi = M.horizon_auc_change_interval(base[s][0], e)
            cells += [f"{100 * M.horizon_auc(e):.1f} [{100 * lo:.1f}, {100 * hi:.1f}]",
                      "–" if not kw else f"{100 * d:+.1f} [{100 * dlo:+.1f}, {100 * dhi:+.1f}]"]
        print(f"| {label or 'defaults'} | " + " | ".join(cells) + " |")
    print("\nStatuses (share of the set's images), defaults:")
    for s in SETS:
        st = base[s][1]
        print(f"- {s}: " + ", ".join(f"{k} {np.mean(st == k):.0%}" for k in (C.OK, C.FOCAL_UNRESOLVED, C.NO_VERTICAL_SUPPORT, C.TOO_FEW_LINES)))
    print("\nThe confidence, defaults (metrics.confidence_reliability):")
    for s in SETS:
        print(f"- {s}, " + confidence_line(M.confidence_reliability(base[s][2], base[s][0])))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
