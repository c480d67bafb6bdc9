"""Accuracy of the shipped demo checkpoint: network alone, network + refinement, the classical
estimator and a trivial upright baseline, on crops of the HELD-OUT validation panoramas and on York
Urban.

    .venv/bin/python bench/eval_demo_checkpoint.py [--checkpoint weights/ctrlc-cpu-small-demo.pth] \\
        [--out out/eval-demo] [--crops-per-pano 10] [--seed 2024] [--card] [--update-docs] [--interim] \\
        [--exclude-trained-by PARENT.pth]

* Panorama crops: the panoramas the run held out: the split rebuilt by ``data.sources.PanoramaSource``
  from the run's folder, ``val_fraction``, ``seed`` and ``split`` (training config stored in the
  checkpoint, or ``--run-config``), checked against the held-out names the checkpoint records
  (runs since they are recorded; a difference is said and only recorded names validate). A run
  from before that (the shipped demo) cannot be checked, and its "shuffle" split moves when the
  folder changes: with panoramas added since the run, some "held-out" ones were trained on. Each gets ``--crops-per-pano``
  crops (``PanoramaSource.crop``: pitch -30..40°, roll ±20°, vertical FoV 40-80°, yaw uniform,
  640x640 or 640x480), camera stream ``default_rng([seed, panorama index, k])``, fixed. Pseudo
  horizontal VPs (``benchmark_builder.pseudo_vps``, as the builder and the training labels) give
  the horizontal line labels; the vertical labels come from the exact zenith.
* York Urban: ``$CTRLC_SHARED_DATA/yud_train/gt.csv`` (default ``../shared/data``), 51 images,
  the true VPs and principal point.
* Methods (``evaluate.run_methods``, one forward per image for both network rows): "network",
  "network + refinement" (``refine.DEFAULT_REFINE``), "classical", "upright" (pitch 0, roll 0,
  FoV = the mean of the training protocol's FoV range: horizon through the image centre).

Writes into ``--out``: ``report.md`` (machine, date, load, command, the tables of
``report.format_tables`` per data set incl. the per-decoder-layer table, the goals), ``results.json``
(every summary, per-image rows), ``horizon_curves_<data>.png`` (``ctrlc_viz.curves``).
``--card`` adds the headline metrics to the model card beside the checkpoint (``weights/*.json`` /
``.md``); ``--update-docs`` replaces the "Demo checkpoint" section of docs/BENCHMARKS.md (between its
markers) by the report. Bad input: one line, exit code 2.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import shlex
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(1, str(Path(__file__).resolve().parents[1]))  # this checkout's packages, whatever is installed
from _common import REPO, machine, shared_data_dir  # noqa: E402

from ctrlc_core import evaluate as E  # noqa: E402
from ctrlc_core import report as R  # noqa: E402
from ctrlc_core.calibrate import ClassicalCalibrator, UprightCalibrator, build_calibrator  # noqa: E402
from ctrlc_core.data.benchmark_builder import pseudo_vps  # noqa: E402
from ctrlc_core.data.records import camera_of  # noqa: E402
from ctrlc_core.data.splits import PROTOCOLS  # noqa: E402
from ctrlc_core.data.formats import DatasetFormatError, load_records  # noqa: E402
from ctrlc_core.data.sources import PanoramaSource, SourceError, parse_source  # noqa: E402
from ctrlc_core.jsonable import json_ready  # noqa: E402
from ctrlc_core.model.card import file_sha256, read_card, write_card  # noqa: E402
from ctrlc_core.model.checkpoint import CheckpointLoadError, checkpoint_provenance, shipped_checkpoint  # noqa: E402
from ctrlc_core.preprocess import PreprocessOptions  # noqa: E402
from ctrlc_core.refine import DEFAULT_REFINE  # noqa: E402
from ctrlc_core.data.splits import held_out_difference  # noqa: E402
from ctrlc_core.train import TrainError, config_from_dict  # noqa: E402

DOCS = REPO / "docs" / "BENCHMARKS.md"
BEGIN, END = "<!-- demo-checkpoint:begin -->", "<!-- demo-checkpoint:end -->"
NET, REF, CLS, UPR = "network", "network + refinement", "classical", "upright"
GOALS = (("horizon AUC ≥ 80 %", "horizon_auc", lambda v: v >= 0.80, 100, "%"),
         ("median up error ≤ 3°", ("up_error_deg", "median"), lambda v: v <= 3.0, 1, "°"),
         ("median FoV error ≤ 6°", ("fov_error_deg", "median"), lambda v: v <= 6.0, 1, "°"))


class BadInput(ValueError):
    pass


def train_config_of(checkpoint: Path, run_config: Path | None):
    """The run's TrainConfig: ``--run-config`` (a run's config.json), else the checkpoint's own."""
    if run_config is not None:
        d = json.loads(run_config.read_text())
        d = d.get("config", d)
    else:
        prov = checkpoint_provenance(checkpoint) or {}
        d = prov.get("train_config")
        if d is None:
            from ctrlc_core.model.official import read_checkpoint

            d = read_checkpoint(checkpoint).get("train_config")
    if not isinstance(d, dict):
        raise BadInput(f"{checkpoint}: no training config inside (export it with ctrlc export-checkpoint, or pass --run-config)")
    try:
        return config_from_dict(d)
    except TrainError as err:
        raise BadInput(str(err)) from None


def recorded_held_out(checkpoint: Path) -> dict | None:
    """The held-out panoramas a checkpoint recorded (exported: its provenance), or None."""
    prov = checkpoint_provenance(checkpoint) or {}
    if prov.get("held_out") is not None:
        return prov["held_out"]
    from ctrlc_core.model.official import read_checkpoint

    return read_checkpoint(checkpoint).get("held_out")


def held_out_source(cfg, panoramas: Path | None, recorded: dict | None = None) -> PanoramaSource:
    """The run's panorama source (its split); ``panoramas`` overrides the folder. ``recorded``:
    the held-out names the checkpoint recorded (runs since the hash split): the split rebuilt
    here is checked against them, what differs is said, and only recorded names validate."""
    specs = [parse_source(s) for s in cfg.data]
    folder = panoramas or next((Path(s.path) for s in specs if s.kind == "panos"), None)
    if folder is None:
        folder = shared_data_dir() / "panoramas"
    try:
        source = PanoramaSource(folder, cfg.source_options())
    except SourceError as err:
        raise BadInput(str(err)) from None
    if recorded:
        names = {n for names in recorded.values() for n in names}
        problem = held_out_difference({source.name: sorted(names)}, {source.name: [p.name for p in source.val]})
        if problem:
            print(f"note: {problem}; evaluating on the recorded held-out panoramas found in {folder}", file=sys.stderr)
            source.val = [p for p in source.train + source.val if p.name in names]
            if not source.val:
                raise BadInput(f"none of the run's held-out panoramas is in {folder}")
    else:
        print("note: the checkpoint records no held-out panoramas (a run before they were recorded): "
              f"the split is rebuilt from its config ({cfg.split}, seed {cfg.seed}) and cannot be checked", file=sys.stderr)
    return source


def drop_trained_by(source: PanoramaSource, others: list[Path], panoramas: Path | None) -> list[str]:
    """Leave out of ``source.val`` the panoramas that each checkpoint of ``others`` trained on (a
    fine-tune's parent: what it learnt from is not held out for the child). A checkpoint that
    records no held-out panoramas is the demo run of 15 December, whose split is rebuilt over the
    60 panoramas the folder then held (``tune_auto.network_split``). -> the names left out."""
    from tune_auto import network_split

    gone = []
    for other in others:
        recorded = recorded_held_out(other)
        if recorded is None:  # the demo run of 15 December: its shuffle split of the 60 panoramas the folder then held
            trained = set(network_split(Path(source.folder))[0])
        else:
            parent = held_out_source(train_config_of(other, None), panoramas or Path(source.folder), recorded)
            trained = {p.name for p in parent.train}
        gone += [p.name for p in source.val if p.name in trained]
        source.val = [p for p in source.val if p.name not in trained]
    if not source.val:
        raise BadInput("no held-out panorama is left once those the --exclude-trained-by checkpoints trained on are left out")
    return gone


def panorama_records(source: PanoramaSource, per_pano: int, seed: int) -> list:
    """``per_pano`` crops of each held-out panorama, with pseudo horizontal VPs where found."""
    records = []
    for i, path in enumerate(tqdm(source.val, desc="crops", unit="panorama", leave=False)):
        for k in range(per_pano):
            rng = np.random.default_rng([seed, i, k])
            rec = source.crop(path, rng)
            geo = camera_of(rec)
            _, hvps, status = pseudo_vps(rec.image, geo, rng)
            if status == "ok" and len(hvps):
                rec.horizontal_vps = np.asarray(hvps)
            records.append(rec)
    return records


def _stat(s: dict, key) -> float:
    return float(s[key[0]][key[1]]) if isinstance(key, tuple) else float(s[key])


def headline(s: dict) -> dict:
    return {"n": s["n"], "horizon_auc": s["horizon_auc"], "up_median": s["up_error_deg"]["median"],
            "up_mean": s["up_error_deg"]["mean"], "pitch_median": s["pitch_error_deg"]["median"],
            "roll_median": s["roll_error_deg"]["median"], "fov_median": s["fov_error_deg"]["median"],
            "vline_accuracy": s["vline_classification"]["accuracy"], "hline_accuracy": s["hline_classification"]["accuracy"]}


def goal_lines(summaries: dict) -> list[str]:
    """The issue's goals on the panorama crops (network + refinement) and the classical comparison."""
    s, c = summaries[REF], summaries[CLS]
    out = []
    for text, key, ok, scale, unit in GOALS:
        v = _stat(s, key)
        out.append(f"{text}: {v * scale:.2f}{unit} ({'met' if ok(v) else 'NOT met'})")
    beats = all(_stat(s, k) < _stat(c, k) for k in (("up_error_deg", "median"), ("fov_error_deg", "median"))) \
        and s["horizon_auc"] > c["horizon_auc"]
    out.append(f"network + refinement beats the classical estimator (horizon AUC, median up and FoV errors): "
               f"{'yes' if beats else 'NO'} (AUC {s['horizon_auc'] * 100:.1f} vs {c['horizon_auc'] * 100:.1f} %)")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", type=Path, help="default: the shipped weights (weights/ctrlc-cpu-small-demo.pth)")
    ap.add_argument("--run-config", type=Path, help="the run's config.json (default: the training config in the checkpoint)")
    ap.add_argument("--panoramas", type=Path, help="the panorama folder (default: the run's panos: source)")
    ap.add_argument("--yud", type=Path, help="York Urban gt.csv (default $CTRLC_SHARED_DATA/yud_train/gt.csv)")
    ap.add_argument("--crops-per-pano", type=int, default=10)
    ap.add_argument("--seed", type=int, default=2024, help="camera stream of the evaluation crops")
    ap.add_argument("--out", type=Path, default=Path("out/eval-demo"))
    ap.add_argument("--card", action="store_true", help="write the headline metrics into the checkpoint's model card")
    ap.add_argument("--update-docs", action="store_true", help="replace the Demo checkpoint section of docs/BENCHMARKS.md")
    ap.add_argument("--interim", action="store_true", help="mark the section INTERIM (weights of a shorter run)")
    ap.add_argument("--exclude-trained-by", type=Path, action="append", default=[], metavar="CKPT",
                    help="leave out the panoramas this checkpoint trained on (a fine-tune's parent); repeatable")
    args = ap.parse_args(argv)
    command = shlex.join(["python", "bench/eval_demo_checkpoint.py", *(sys.argv[1:] if argv is None else argv)])
    load_start = os.getloadavg()[0]
    try:
        ckpt = args.checkpoint or shipped_checkpoint()
        if ckpt is None or not Path(ckpt).is_file():
            raise BadInput(f"checkpoint not found: {ckpt or 'no --checkpoint and no shipped weights'}")
        if args.crops_per_pano < 1:
            raise BadInput("--crops-per-pano must be at least 1")
        args.out.mkdir(parents=True, exist_ok=True)
        cfg = train_config_of(Path(ckpt), args.run_config)
        network, _ = build_calibrator(ckpt, "network")
        source = held_out_source(cfg, args.panoramas, recorded_held_out(Path(ckpt)))
        left_out = drop_trained_by(source, args.exclude_trained_by, args.panoramas)
        if left_out:
            print(f"note: {len(left_out)} held-out panoramas left out, trained on by "
                  f"{', '.join(map(str, args.exclude_trained_by))}: {', '.join(left_out)}", file=sys.stderr)
        yud = args.yud or shared_data_dir() / "yud_train" / "gt.csv"
        data = {}
        data["panorama crops"] = panorama_records(source, args.crops_per_pano, args.seed)
        if yud.is_file():
            data["York Urban"] = load_records(yud)[1]
        else:
            print(f"note: York Urban not found at {yud}; panorama crops only", file=sys.stderr)
    except (BadInput, CheckpointLoadError, DatasetFormatError, OSError, ValueError) as err:
        print(f"error: {' '.join(str(err).split())}", file=sys.stderr)
        return 2

    fov_mean = float(np.mean(PROTOCOLS[cfg.protocol].vfov_deg))
    methods = [E.EvalMethod(network, {NET: None, REF: DEFAULT_REFINE}, layers=True),
               E.EvalMethod(ClassicalCalibrator(PreprocessOptions(seed=network.options.seed)), {CLS: None}),
               E.EvalMethod(UprightCalibrator(fov_mean), {UPR: None})]
    results, sections = {}, []
    from ctrlc_viz.curves import save_horizon_curves

    for name, records in data.items():
        bar = tqdm(total=len(records), desc=name, unit="image")
        run = E.run_methods(records, methods, progress=bar.update)
        bar.close()
        summaries = {k: r.summary for k, r in run.results.items()}
        layers = {NET: [r.summary for r in run.layer_results[NET]], REF: [r.summary for r in run.layer_results[REF]]}
        slug = name.lower().replace(" ", "_")
        save_horizon_curves(args.out / f"horizon_curves_{slug}.png", run.curves(), title=f"{name}: {Path(ckpt).name}")
        results[name] = {"n": len(run.records), "left_out": run.errors, "summaries": summaries, "layer_summaries": layers,
                         "headline": {k: headline(s) for k, s in summaries.items()}, "rows": E.csv_rows(run.results)}
        if name == "panorama crops":
            sizes = sorted({f"{r.width}x{r.height}" for r in run.records})
            counts = {sz: sum(f"{r.width}x{r.height}" == sz for r in run.records) for sz in sizes}
            what = (f"{len(run.records)} crops of the {len(source.val)} held-out panoramas ({', '.join(p.name for p in source.val)}; "
                    f"the run's split: val_fraction {cfg.val_fraction}, seed {cfg.seed}), {args.crops_per_pano} per panorama, "
                    f"{', '.join(f'{v} at {k}' for k, v in counts.items())}, pitch −30…40°, roll ±20°, vFoV "
                    f"{PROTOCOLS[cfg.protocol].vfov_deg[0]:g}–{PROTOCOLS[cfg.protocol].vfov_deg[1]:g}°, seed {args.seed}; "
                    f"{sum(r.horizontal_vps is not None for r in run.records)} with pseudo horizontal VPs (horizontal line labels)")
            results[name]["goals"] = goal_lines(summaries)
        else:
            what = f"{len(run.records)} images of {yud} (true VPs and principal point)"
        sections.append((name, what, R.format_tables(summaries, layers), results[name].get("goals")))

    sha = file_sha256(ckpt)
    date = datetime.datetime.now().strftime("%Y-%m-%d %H:%M")
    load_end = os.getloadavg()[0]
    mach = machine().rsplit(", load", 1)[0] + ", no GPU"
    lines = [BEGIN, "## Demo checkpoint", "",
             f"{date}, {mach}, load {load_start:.1f} at the start and {load_end:.1f} at the end. Weights: `" + str(Path(ckpt).relative_to(REPO) if Path(ckpt).resolve().is_relative_to(REPO) else ckpt)
             + f"` (sha256 `{sha[:16]}…`; what they are: the model card beside them). Command:", "",
             f"```bash\n{command}\n```", "",
             f"Methods: **{NET}** and **{REF}** (`refine.DEFAULT_REFINE`) from one forward per image; **{CLS}** (the "
             f"line-based estimator); **{UPR}**: the trivial baseline, pitch 0, roll 0, FoV {fov_mean:g}° (mean of the "
             "training range), i.e. the horizon through the image centre. Line accuracy: vertical labels from the exact "
             "zenith, horizontal ones from the true (York Urban) or pseudo (crops) horizontal VPs. Curves: "
             f"`{args.out}/horizon_curves_*.png`.", ""]
    if args.interim:
        lines += ["**INTERIM weights**: these numbers are for the interim export of a shorter run of the same recipe; "
                  "rerun the command above (without `--interim`) on the final weights.", ""]
    for name, what, tables, goals in sections:
        lines += [f"### {name}", "", what + ".", "", tables, ""]
        if goals:
            lines += ["Goals (network + refinement, panorama crops): " + "; ".join(goals) + ".", ""]
    w, h = network.config.input_size
    made = (f"fine-tuned for about {_train_time(ckpt)} from `{cfg.init_weights}`" if cfg.init_weights
            else f"trained for about {_train_time(ckpt)} from random init")
    lines += [f"What limits it: a {sum(p.numel() for p in network.net.parameters()) / 1e6:.1f} M-parameter network at "
              f"{w}×{h} input {made} on 2 CPU cores, on synthetic streets and crops of at most 119 panoramas; "
              "paper-level accuracy needs GSV/SUN360 training on GPUs (`bench/gpu_train.sh`) or the official "
              "checkpoints (`--checkpoint`).", END]
    report = "\n".join(lines) + "\n"
    (args.out / "report.md").write_text(report)
    (args.out / "results.json").write_text(json.dumps(json_ready({"date": date, "machine": mach, "command": command,
                                                                   "checkpoint": str(ckpt), "sha256": sha, "data": results}),
                                                      allow_nan=True) + "\n")
    print(report)
    if args.card:
        card = read_card(ckpt)
        if card is None:
            print(f"note: no model card beside {ckpt} (ctrlc export-checkpoint writes one); --card skipped", file=sys.stderr)
        else:
            card["metrics"] = json_ready({"date": date, "machine": mach, "command": command, "sha256": sha, "interim": args.interim,
                                          "datasets": {k: {"n": v["n"], "headline": v["headline"]} for k, v in results.items()},
                                          "goals": results["panorama crops"].get("goals")})
            for path in write_card(ckpt, card):
                print(f"{path}: metrics written")
    if args.update_docs:
        text = DOCS.read_text()
        if BEGIN in text and END in text:
            text = text[: text.index(BEGIN)] + report.rstrip("\n") + text[text.index(END) + len(END):]
        else:
            text = text.rstrip("\n") + "\n\n" + report
        DOCS.write_text(text)
        print(f"{DOCS}: Demo checkpoint section updated")
    print(f"{args.out}: report.md, results.json, horizon curves")
    return 0


def _train_time(ckpt) -> str:
    card = read_card(ckpt) or {}
    t = card.get("training") or {}
    return f"{t['wall_s'] / 60:.0f} minutes ({t.get('images_seen')} images)" if t.get("wall_s") else "tens of minutes"


if __name__ == "__main__":
    sys.exit(main())
