"""The model card of an exported checkpoint: ``<weights>.json`` (everything, machine-readable) and
``<weights>.md`` (the same for people), side by side with the ``.pth``.

The card says what the weights are (architecture, how many parameters, stored dtype, size,
SHA-256), how they were made (the ``ctrlc train`` command, the log summary: steps, images seen,
wall time, final losses, best validation metrics, the backbone's init) and, once
``bench/eval_demo_checkpoint.py`` has measured them, the accuracy on the held-out panorama crops
and York Urban (``metrics``). Plain data and text; nothing here draws.
"""

from __future__ import annotations

import hashlib
import json
import os
from os import PathLike
from pathlib import Path

from ..jsonable import json_ready
from ..report import validation_line
from .configs import feature_stride

def grid_text(config: dict) -> str:
    """The attention grid the network's input gives, e.g. ``16x16`` (stride 32, or 16 with
    ``dilation``)."""
    w, h = config.get("input_size") or (0, 0)
    stride = feature_stride(bool(config.get("dilation")), int(config.get("backbone_layers", 4)))
    return f"{-(-int(h) // stride)}x{-(-int(w) // stride)}"


def backbone_variant(config: dict) -> str:
    """How the backbone differs from the official four strided stages (``ModelConfig`` as a
    dict): "layer4 dilated", "no layer4", or ""."""
    return "layer4 dilated" if config.get("dilation") else "no layer4" if config.get("backbone_layers", 4) == 3 else ""


def what_it_is(config: dict, run: dict | None = None) -> str:
    """The card's opening paragraph for a network of this (``ModelConfig`` as a dict) config;
    ``run``: the run's config.json (its ``config``: preset, ``init_weights``; its resolved
    ``device``), where the export found one."""
    run = run or {}
    train = run.get("config") or {}
    w, h = config.get("input_size") or (0, 0)
    variant = backbone_variant(config)
    layer4 = f", {variant} (stride 16)" if variant else ""
    device = str(run.get("device") or "")
    where = "a GPU" if device.startswith("cuda") else "a CPU with no GPU" if device else "an unrecorded device"
    start = (f"fine-tuned from `{train['init_weights']}`" if train.get("init_weights") else
             "from random initialization unless the card's notes say ImageNet weights were given")
    preset = f"the `{train['model']}` preset: " if train.get("model") else ""
    return (f"A CTRL-C network ({preset}{str(config.get('backbone', '?')).replace('resnet', 'ResNet-')} "
            f"backbone{layer4}, hidden {config.get('hidden_dim')}, {config.get('enc_layers')}+{config.get('dec_layers')} "
            f"transformer layers, {w}x{h} input, {grid_text(config)} attention cells, {config.get('max_lines')} line slots) "
            f"trained on {where}, {start}, on procedural synthetic street scenes and random-camera crops of real "
            "panoramas (split by panorama; the held-out ones are only used to validate). It is a demo model: it makes "
            "the tools work end to end without downloads. It is far from the paper's accuracy, which needs "
            "GSV/SUN360-scale training on GPUs or the official checkpoints (`--checkpoint`).")


def card_paths(weights: str | PathLike) -> tuple[Path, Path]:
    """(``.json``, ``.md``) beside ``weights``."""
    w = Path(weights)
    return w.with_suffix(".json"), w.with_suffix(".md")


def file_sha256(path: str | PathLike) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def build_card(weights: str | PathLike, config: dict, provenance: dict, num_parameters: int,
               weights_dtype: str) -> dict:
    """The card of an exported file (``checkpoint.export_checkpoint``'s provenance, the model
    config as a dict, its parameter count); ``metrics`` None until measured."""
    w = Path(weights)
    prov = dict(provenance)
    return json_ready({
        "file": w.name, "size_bytes": w.stat().st_size, "sha256": file_sha256(w), "weights_dtype": weights_dtype,
        "num_parameters": int(num_parameters), "model_config": config, "what_it_is": what_it_is(config, prov.get("run_config")),
        "recipe": {"make": "make train-demo", "train_command": prov.get("train_command"),
                   "export_command": prov.get("export_command")},
        "training": prov.get("log_summary"), "provenance": {k: v for k, v in prov.items() if k != "log_summary"},
        "metrics": None,
    })


def read_card(weights: str | PathLike) -> dict | None:
    js, _ = card_paths(weights)
    return json.loads(js.read_text()) if js.is_file() else None


def _atomic_write_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def write_card(weights: str | PathLike, card: dict) -> tuple[Path, Path]:
    """Write ``card`` as ``<weights>.json`` and its markdown ``<weights>.md``; -> both paths."""
    js, md = card_paths(weights)
    _atomic_write_text(js, json.dumps(json_ready(card), indent=2, allow_nan=False) + "\n")
    _atomic_write_text(md, card_markdown(card))
    return js, md


def _fmt(v, spec: str = ".2f", scale: float = 1.0) -> str:
    return "–" if v is None else format(v * scale, spec)


def headline_rows(metrics: dict) -> list[str]:
    """One markdown row per (data set, method): horizon AUC %, up median / mean °, FoV median °."""
    rows = ["| data | method | n | horizon AUC % | up ° median / mean | pitch ° median | roll ° median | FoV ° median |",
            "|---|---|---|---|---|---|---|---|"]
    for data, d in metrics.get("datasets", {}).items():
        for method, s in d.get("headline", {}).items():
            rows.append(f"| {data} | {method} | {s.get('n')} | {_fmt(s.get('horizon_auc'), '.1f', 100)} | "
                        f"{_fmt(s.get('up_median'))} / {_fmt(s.get('up_mean'))} | {_fmt(s.get('pitch_median'))} | "
                        f"{_fmt(s.get('roll_median'))} | {_fmt(s.get('fov_median'))} |")
    return rows


def card_markdown(card: dict) -> str:
    """The card as markdown (what, how made, training summary, measured metrics)."""
    t = card.get("training") or {}
    prov = card.get("provenance") or {}
    cfg = card.get("model_config") or {}
    lines = [f"# {card['file']}", "", card["what_it_is"], "",
             f"- file: `{card['file']}`, {card['size_bytes'] / 2**20:.1f} MiB, {card['weights_dtype']} weights "
             f"(loaded as float32), {card['num_parameters'] / 1e6:.2f} M parameters, sha256 `{card['sha256'][:16]}…`",
             f"- architecture: `{cfg.get('backbone')}`{f' ({backbone_variant(cfg)})' if backbone_variant(cfg) else ''}, hidden "
             f"{cfg.get('hidden_dim')}, {cfg.get('enc_layers')}+{cfg.get('dec_layers')} layers, input "
             f"{'x'.join(str(v) for v in cfg.get('input_size') or ())} ({grid_text(cfg)} attention grid), "
             f"{cfg.get('max_lines')} line slots",
             f"- from `{prov.get('source')}` (step {prov.get('step')}, epoch {prov.get('epoch')}), exported "
             f"{prov.get('exported')} with torch {prov.get('torch')}", "",
             "## How it was made", "", "```bash", "# the run",
             f"{card['recipe'].get('train_command') or card['recipe']['make']}",
             f"{card['recipe'].get('export_command') or ''}", "```", ""]
    if t:
        fin = t.get("final_train") or {}
        lines += ["## Training log summary", "",
                  f"- {t.get('steps')} steps (epoch {t.get('epoch')}), {t.get('images_seen')} images seen "
                  f"(batch {t.get('batch_size')}), {t.get('wall_s', 0) / 60:.1f} min wall time, "
                  f"{_fmt(t.get('images_per_s'), '.1f')} images/s; stop: {t.get('stop') or 'log ends (time limit / in progress)'}",
                  f"- final training losses (last logged window, last decoder layer): total {_fmt(fin.get('loss'), '.3f')}, "
                  + ", ".join(f"{k.removeprefix('loss_')} {v:.3f}" for k, v in fin.items() if k.startswith("loss_")),
                  *[f"- {what} validation (step {v.get('step')}, {v.get('n')} crops of held-out panoramas + synthetic "
                    f"scenes): {validation_line(v, lines=True)}"
                    for what, v in (("best", t.get("best_val")), ("last", t.get("last_val"))) if v]]
        lines += [f"- note: {n}" for n in t.get("notes", [])]
        lines.append("")
    m = card.get("metrics")
    lines += ["## Measured accuracy", ""]
    if not m:
        lines += ["Not measured yet: `python bench/eval_demo_checkpoint.py --checkpoint "
                  f"weights/{card['file']} --out out/eval-demo --card --update-docs`.", ""]
    else:
        lines += (["**INTERIM weights** (a shorter run of the same recipe); the final export replaces them.", ""]
                  if m.get("interim") else [])
        lines += [f"{m.get('date')}, {m.get('machine')}; `{m.get('command')}`"
                  + (" (for weights with another sha256)" if m.get("sha256") not in (None, card["sha256"]) else ""), ""]
        lines += headline_rows(m) + ["", "Full tables: docs/BENCHMARKS.md, \"Demo checkpoint\"."]
        if m.get("goals"):
            lines += ["", "Goals (panorama crops, network + refinement): " + "; ".join(m["goals"])]
        lines.append("")
    return "\n".join(lines)


__all__ = ["build_card", "card_markdown", "card_paths", "file_sha256", "grid_text", "headline_rows", "read_card",
           "what_it_is", "write_card"]
