"""Inference and training-step time of the networks of ``ctrlc train`` run folders (issue 24's
architecture study), in one process, one after another, alternating.

    .venv/bin/python bench/arch_speed.py RUN_DIR [RUN_DIR ...] [--repeats 5] [--threads 2]

Per run: its network (``config.json``; random weights: the time does not depend on them) at its
input size with all its line slots valid, batch 1, ``prepare_for_inference`` fp32 (what
``ctrlc calibrate`` runs): median forward time; and one training step (forward, the loss on every
layer, backward, AdamW) at batch 8 on random inputs: median time. ``--repeats`` rounds, each timing
every run once, so load drifts hit all runs alike. Prints a Markdown table with the machine.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO), str(REPO / "bench")]

from _common import machine  # noqa: E402

from ctrlc_core.fastpath import prepare_for_inference  # noqa: E402
from ctrlc_core.losses import CTRLCCriterion  # noqa: E402
from ctrlc_core.model import build_model  # noqa: E402
from ctrlc_core.model.card import grid_text  # noqa: E402
from ctrlc_core.train.config import config_from_dict  # noqa: E402


def inputs(config, batch: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    w, h = config.input_size
    lines = torch.nn.functional.normalize(torch.randn(batch, config.max_lines, 3, generator=g), dim=-1)
    return torch.randn(batch, 3, h, w, generator=g), lines, torch.ones(batch, config.max_lines, dtype=torch.bool)


def targets(lines: torch.Tensor, mask: torch.Tensor, seed: int = 1) -> dict:
    """A batch's targets (``losses`` module docstring): random geometry for the lines given."""
    g = torch.Generator().manual_seed(seed)
    b = len(lines)
    unit = lambda *s: torch.nn.functional.normalize(torch.randn(*s, generator=g), dim=-1)  # noqa: E731
    return {"lines": lines, "line_mask": mask, "zvp": unit(b, 3), "hvps": unit(b, 2, 3), "hl": unit(b, 3),
            "fovy": torch.rand(b, 1, generator=g) + 0.5}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path, metavar="RUN_DIR")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    nets = {}
    for run in args.runs:
        path = run / "config.json"
        if not path.is_file():
            print(f"arch_speed: {run}: not a run folder (no config.json)", file=sys.stderr)
            return 2
        config = config_from_dict(json.loads(path.read_text())["config"]).model_config()
        torch.manual_seed(0)
        model = build_model(config)
        fast = prepare_for_inference(model.eval(), "fp32")
        model.train()
        opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=1e-5)
        eight = inputs(config, 8)
        nets[run] = (config, fast, model, opt, CTRLCCriterion(), inputs(config, 1), eight, targets(*eight[1:]))
    times = {run: ([], []) for run in args.runs}
    for _ in range(args.repeats + 1):  # the first round warms up
        for run, (config, fast, model, opt, crit, one, eight, tgt) in nets.items():
            t = time.perf_counter()
            with torch.inference_mode():
                fast(*one)
            forward = time.perf_counter() - t
            t = time.perf_counter()
            out = model(*eight)
            loss, _ = crit(out, tgt)
            opt.zero_grad()
            loss.backward()
            opt.step()
            times[run][0].append(forward)
            times[run][1].append(time.perf_counter() - t)
    print(f"{machine()}; torch {torch.__version__}, {args.threads} threads, median of {args.repeats} rounds after one warm-up\n")
    print("| run | backbone | encoder + decoder layers | attention grid | parameters (M) | inference forward, batch 1 (ms) | training step, batch 8 (s) |")
    print("|---|---|---|---|---|---|---|")
    for run, (config, _, model, *_rest) in nets.items():
        fwd, step = (np.median(v[1:]) for v in times[run])
        bb = config.backbone + (", layer4 dilated" if config.dilation else ", no layer4" if config.backbone_layers == 3 else "")
        grid = grid_text({"input_size": list(config.input_size), "dilation": config.dilation, "backbone_layers": config.backbone_layers})
        print(f"| {run} | {bb} | {config.enc_layers} + {config.dec_layers} | {grid} | "
              f"{sum(p.numel() for p in model.parameters()) / 1e6:.2f} | {fwd * 1e3:.0f} | {step:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
