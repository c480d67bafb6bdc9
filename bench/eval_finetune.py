"""Checkpoints side by side on crops of panoramas none of them trained on (issue 24's study).

    .venv/bin/python bench/eval_finetune.py RUN_DIR [RUN_DIR ...] [--crops-per-pano 6] [--yud]
        [--decoder-layers K,K] [--without-image] [--without-lines] [--baseline RUN_DIR]

The panoramas: those every RUN_DIR's config.json held out, minus those the shipped demo network
trained on (``bench/tune_auto.network_split``), so the shipped weights compare fairly too. Each
gets ``--crops-per-pano`` GSV-protocol 640x480 crops (fixed seeds). Every checkpoint (the shipped
one first, then each run's ``last.pth``) answers every crop with the network alone and with the
line-score refinement: horizon AUC with a 95% bootstrap interval over the crops, its change from
the shipped weights (same method) with a paired bootstrap interval (the same crops drawn for
both), median up and FoV errors, and the attention grid at the network's input. ``--yud``: York
Urban train (51 images, definition (a)) too, which none of them trained on. ``--decoder-layers``:
the shipped network cut to its first K decoder layers too, no retraining (``init_layers=map``; the
loss on every layer trains each to answer). ``--without-image``: every checkpoint also with its
image features zeroed (``input_proj`` 0: the transformer sees only the positions and the line
tokens), what the image adds. ``--without-lines``: every checkpoint also answering with no line
token (network alone: the refinement needs line scores), what the image alone gives, and how
much those answers vary over the images (a spread near 0 is one answer for all: a prior).
``--baseline``: the change column against that run (one of RUN_DIR) instead of the shipped
weights; a variant's change is against the baseline's same variant. Prints Markdown tables.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO), str(REPO / "bench")]

from ctrlc_core import metrics as M  # noqa: E402
from ctrlc_core.calibrate import build_calibrator  # noqa: E402
from ctrlc_core.data.formats import load_records  # noqa: E402
from ctrlc_core.data.records import load_panorama, loaded_record, panorama_crop_record  # noqa: E402
from ctrlc_core.data.splits import PROTOCOLS, sample_view  # noqa: E402
from ctrlc_core.evaluate import image_errors  # noqa: E402
from ctrlc_core.model.card import grid_text  # noqa: E402
from ctrlc_core.model.shipped import shipped_checkpoint  # noqa: E402
from ctrlc_core.refine import DEFAULT_REFINE, refine_calibration  # noqa: E402

SHARED = REPO.parent / "shared" / "data"


def panoramas(runs: list[Path]) -> list[str]:
    from tune_auto import network_split

    shipped_trained, _ = network_split(SHARED / "panoramas")
    held = None
    for run in runs:
        names = set()
        for files in json.loads((run / "config.json").read_text())["held_out"].values():
            names |= set(files)
        held = names if held is None else held & names
    return sorted((held or set()) - set(shipped_trained))


def cut_decoder(checkpoint: Path, layers: int, folder: Path) -> Path:
    """``checkpoint``'s network with only its first ``layers`` decoder layers, saved in ``folder``."""
    from ctrlc_core.model import build_model
    from ctrlc_core.model.checkpoint import load_model, save_checkpoint
    from ctrlc_core.train.engine import init_from

    config = load_model(checkpoint)[0].config
    if not 1 <= layers <= config.dec_layers:
        raise ValueError(f"{layers} decoder layers: the network has {config.dec_layers}")
    model = build_model(config.replace(dec_layers=layers))
    init_from(model, str(checkpoint), "map")
    path = folder / f"decoder{layers}.pth"
    save_checkpoint(model, path)
    return path


def without_image(checkpoint: Path, folder: Path, name: str) -> Path:
    """``checkpoint``'s network with ``input_proj`` zeroed (no image feature reaches the
    transformer; positions and line tokens still do), saved as ``folder/name``."""
    import torch

    from ctrlc_core.model.checkpoint import load_model, save_checkpoint

    model = load_model(checkpoint)[0]
    with torch.no_grad():
        model.input_proj.weight.zero_()
        model.input_proj.bias.zero_()
    path = folder / name
    save_checkpoint(model, path)
    return path


NO_IMAGE, NO_LINES = ", image features zeroed", ", no line tokens"


def variant_suffix(label: str) -> str:
    """The variant a row's label names (``NO_IMAGE``, ``NO_LINES``) or ""."""
    return next((v for v in (NO_IMAGE, NO_LINES) if label.endswith(v)), "")


def lines_removed(prepared):
    """``prepared`` with every line slot masked: the network answers from the image alone
    (the same as training's ``line_dropout`` samples)."""
    return dataclasses.replace(prepared, lines=np.zeros_like(prepared.lines), mask=np.zeros_like(prepared.mask),
                               index=np.full_like(prepared.index, -1))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path, metavar="RUN_DIR", help="ctrlc train run folders (config.json, last.pth)")
    ap.add_argument("--crops-per-pano", type=int, default=6)
    ap.add_argument("--yud", action="store_true", help="York Urban train too")
    ap.add_argument("--decoder-layers", default="", help="comma list K: the shipped network cut to its first K decoder layers too")
    ap.add_argument("--without-image", action="store_true", help="every checkpoint with its image features zeroed too")
    ap.add_argument("--without-lines", action="store_true", help="every checkpoint answering without line tokens too")
    ap.add_argument("--baseline", type=Path, help="one of RUN_DIR: the changes are against it, not the shipped weights")
    args = ap.parse_args()
    if args.baseline is not None and args.baseline not in args.runs:
        print(f"eval_finetune: --baseline {args.baseline}: not one of the RUN_DIRs", file=sys.stderr)
        return 2
    base_label = "shipped demo" if args.baseline is None else str(args.baseline)
    try:
        cuts = [int(k) for k in args.decoder_layers.split(",") if k.strip()]
    except ValueError:
        print(f"eval_finetune: --decoder-layers {args.decoder_layers!r}: expected a comma list of integers", file=sys.stderr)
        return 2
    for run in args.runs:
        if not ((run / "config.json").is_file() and (run / "last.pth").is_file()):
            print(f"eval_finetune: {run}: not a run folder (it needs config.json and last.pth)", file=sys.stderr)
            return 2
    names = panoramas(args.runs)
    records = []
    for k, name in enumerate(names):
        pano = load_panorama(SHARED / "panoramas" / name)
        rng = np.random.default_rng([0, k])
        for j in range(args.crops_per_pano):
            fov, pitch, roll, yaw = sample_view(rng, PROTOCOLS["gsv"])
            records.append(panorama_crop_record(pano, (640, 480), *np.radians([fov, pitch, roll]), yaw, f"{name}#{j}"))
    print(f"{len(names)} panoramas held out by every run and never trained on by the shipped network, "
          f"{len(records)} crops: {', '.join(names)}\n")
    sets = [("crops", records)]
    if args.yud:
        _, recs = load_records(SHARED / "yud_train" / "gt.csv")
        sets.append(("York Urban train", [loaded_record(r) for r in recs]))
    rows, spread = {}, {}
    scratch = tempfile.TemporaryDirectory(prefix="eval-finetune-")
    try:
        cut = [(f"shipped demo, first {k} decoder layer(s)", cut_decoder(shipped_checkpoint(), k, Path(scratch.name))) for k in cuts]
    except ValueError as err:
        print(f"eval_finetune: --decoder-layers: {err}", file=sys.stderr)
        return 2
    weights = [("shipped demo", shipped_checkpoint())] + [(str(r), r / "last.pth") for r in args.runs]
    variants = [(label, ckpt, False) for label, ckpt in weights[:1] + cut + weights[1:]]
    if args.without_image:
        variants += [(label + NO_IMAGE, without_image(ckpt, Path(scratch.name), f"no_image_{k}.pth"), False)
                     for k, (label, ckpt) in enumerate(weights)]
    if args.without_lines:
        variants += [(label + NO_LINES, ckpt, True) for label, ckpt in weights]
    for label, ckpt, no_lines in variants:
        net, _ = build_calibrator(str(ckpt), method="network")
        grid = grid_text(dataclasses.asdict(net.config))
        for set_name, recs in sets:
            results = {"network": []} if no_lines else {"network": [], "network + refinement": []}
            for rec in recs:
                if no_lines:
                    blind = net.calibrate_prepared([lines_removed(net.prepare(rec.image))])[0]
                    results["network"].append(image_errors(blind, rec, line_labels=False))
                    spread.setdefault((set_name, label), []).append((blind.pitch, blind.roll))
                    continue
                cal = net.calibrate(rec.image)
                for method, c in (("network", cal), ("network + refinement", refine_calibration(cal, DEFAULT_REFINE))):
                    results[method].append(image_errors(c, rec, line_labels=False))
            for method, errs in results.items():
                rows[(set_name, label, method)] = (grid, errs)
    for set_name, recs in sets:
        print(f"\n{set_name}, {len(recs)} images\n")
        print(f"| weights | attention grid | method | horizon AUC % [95% CI] | change from {'shipped' if args.baseline is None else base_label}, "
              "points [paired 95% CI] | up ° median | FoV ° median |")
        print("|---|---|---|---|---|---|---|")
        for (s_name, label, method), (grid, errs) in rows.items():
            if s_name != set_name:
                continue
            hor = np.array([e["horizon_error"] for e in errs], float)
            lo, hi = M.horizon_auc_interval(hor)
            ref = base_label + variant_suffix(label)  # a variant against the baseline's same variant
            base = np.array([e["horizon_error"] for e in rows[(set_name, ref, method)][1]], float)
            d, dlo, dhi = M.horizon_auc_change_interval(base, hor)
            change = "–" if label == ref else f"{d * 100:+.1f} [{dlo * 100:+.1f}, {dhi * 100:+.1f}]"
            up = np.nanmedian([e["up_error_deg"] for e in errs])
            fov = np.nanmedian([e["fov_error_deg"] for e in errs])
            print(f"| {label} | {grid} | {method} | {M.horizon_auc(hor) * 100:.1f} [{lo * 100:.1f}, {hi * 100:.1f}] | {change} | {up:.2f} | {fov:.2f} |")
        for (s_name, label), answers in spread.items():
            if s_name == set_name:  # near 0: the same answer for every image, a prior, not a reading of the image
                pitch, roll = np.degrees(np.std(np.array(answers, float), axis=0))
                print(f"\n{label}: the answers' spread over the images (std): pitch {pitch:.3f}°, roll {roll:.3f}°")
    return 0


if __name__ == "__main__":
    sys.exit(main())
