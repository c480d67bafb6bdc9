"""Training throughput of ``ctrlc train``: the data loader alone, the training step alone, and the
two together (the engine's loop, data loading included). Images per second, all ranks' images.

    .venv/bin/python bench/bench_train.py                                  # cpu-small, synthetic + panoramas
    .venv/bin/python bench/bench_train.py --config paper --device cuda --precision bf16 --workers 14

* loader: the engine's DataLoader (``train.build_data``: the same sources, workers, collate)
  iterated for ``--steps`` batches after its workers are up (``--warmup`` batches);
* step: ``Trainer.train_step`` (forward, the five losses on every layer, backward, clipping,
  AdamW) on ``--warmup`` batches taken from that loader beforehand and cycled: no loading;
* train: ``train.train`` itself for ``--warmup + --steps`` steps (``max_steps``), images/s from
  its JSONL log after the warm-up steps: what a run gets.

The loader must deliver at least twice what the step consumes, so that the training never
waits on data (``data_wait`` in the log says how much it did).
"""

from __future__ import annotations

import argparse
import itertools
import json
import shutil
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path

import torch

from _common import machine, shared_data_dir
from ctrlc_core import train as T
from ctrlc_core.train.distributed import Distributed


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="cpu-small", choices=sorted(T.RECIPES))
    ap.add_argument("--data", action="append", help="sources (default: synthetic:1 and the shared panoramas:1)")
    ap.add_argument("--steps", type=int, default=20, help="timed steps / batches")
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--workers", type=int, default=None, help="DataLoader workers (default: the recipe's)")
    ap.add_argument("--device", default=None)
    ap.add_argument("--precision", default=None)
    ap.add_argument("--only", action="append", choices=("loader", "step", "train"))
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    args = ap.parse_args()
    data = args.data or ["synthetic:1", f"panos:{shared_data_dir() / 'panoramas'}:1"]
    out = Path(tempfile.mkdtemp(prefix="ctrlc_bench_train_"))
    changes = {"data": tuple(data), "val_size": 0, "progress": False, "out": str(out / "run"), "checkpoint_every": 0,
               "preview_every": 0, "log_every": 1}
    for key, value in (("num_workers", args.workers), ("device", args.device), ("precision", args.precision)):
        if value is not None:
            changes[key] = str(value)
    cfg = T.apply_overrides(T.apply_overrides(T.RECIPES[args.config], changes), args.set)
    only = set(args.only or ("loader", "step", "train"))
    print(f"# {datetime.now().strftime('%Y-%m-%d %H:%M')}  {machine()}")
    print(f"# command: {' '.join(sys.argv)}")
    print(f"# config {args.config}: model {cfg.model}, input {cfg.input_size[0]}x{cfg.input_size[1]}, {cfg.num_lines} lines, "
          f"batch {cfg.batch_size}, {cfg.precision}, workers {cfg.num_workers}, torch threads {cfg.threads or torch.get_num_threads()}, "
          f"data {', '.join(cfg.data)}")
    results = {}
    try:
        ddp = Distributed(cfg.device)
        trainer = T.Trainer(cfg, ddp) if only & {"step", "loader"} else None
        if trainer is not None:
            batches = T.epoch_batches(trainer.loader)
            t = time.perf_counter()
            warm = [next(batches) for _ in range(max(1, args.warmup))]  # workers started, batches for the step
            print(f"# loader start-up and {len(warm)} batches: {time.perf_counter() - t:.1f} s")
            if "loader" in only:
                t = time.perf_counter()
                for _ in range(args.steps):
                    next(batches)
                results["loader"] = args.steps * cfg.batch_size / (time.perf_counter() - t)
            trainer.data.close()
            if "step" in only:
                cycle = itertools.cycle(warm)
                trainer.train_step(next(cycle))  # first-call overheads
                if ddp.device.type == "cuda":
                    torch.cuda.synchronize()
                t = time.perf_counter()
                for _ in range(args.steps):
                    trainer.train_step(next(cycle))
                if ddp.device.type == "cuda":
                    torch.cuda.synchronize()
                results["step"] = args.steps * cfg.batch_size / (time.perf_counter() - t)
            trainer.log.close()
            del trainer
        if "train" in only:
            run = T.apply_overrides(cfg, {"out": str(out / "train"), "max_steps": args.warmup + args.steps})
            T.train(run, echo=None)
            lines = [json.loads(x) for x in (out / "train" / "log.jsonl").read_text().splitlines()]
            steps = [x for x in lines if x["kind"] == "train"]
            timed = [x for x in steps if x["step"] > args.warmup]
            t0 = next(x["time"] for x in steps if x["step"] == args.warmup)
            results["train"] = len(timed) * cfg.batch_size / (timed[-1]["time"] - t0)
            results["train_data_wait"] = sum(x["data_wait"] for x in timed) / len(timed)
    finally:
        shutil.rmtree(out, ignore_errors=True)
    print("| what | images/s |\n| --- | --- |")
    for key, name in (("loader", "data loader alone"), ("step", "training step alone (no loading)"),
                      ("train", "training, data loading included (ctrlc train)")):
        if key in results:
            print(f"| {name} | {results[key]:.2f} |")
    if "loader" in results and "step" in results:
        print(f"loader / step: {results['loader'] / results['step']:.2f}x (target >= 2)")
    if "train_data_wait" in results:
        print(f"training waited on data {results['train_data_wait'] * 100:.0f}% of the time")
    return 0


if __name__ == "__main__":
    sys.exit(main())
