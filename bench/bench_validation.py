"""Time of one validation pass of ``ctrlc train`` (``train.validate_model``): the forward over the
validation samples and the metrics of every decoder layer, split into the two.

    .venv/bin/python bench/bench_validation.py                       # this checkout
    .venv/bin/python bench/bench_validation.py --repo /tmp/before    # another checkout, same interpreter

cpu-small recipe (random init, seed 0), ``--val-size`` synthetic validation scenes (the recipe's
sizes: 256x256 input, 256 line slots); median of ``--repeats`` passes after one warm-up; then the
forwards alone, and the pass again with its forwards replaced by their stored outputs (what the
losses and the metrics of every decoder layer cost).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from datetime import datetime
from pathlib import Path

from _common import REPO, machine

CHILD = r"""
import json, statistics, sys, time
import torch
from ctrlc_core import train as T
try:  # the package layout (ctrlc_core/train/), or the single train.py of older revisions
    from ctrlc_core.train import validation as F
    from ctrlc_core.data.sources import make_source, parse_source
    FORWARD = "forward"
except ImportError:
    F, FORWARD, make_source, parse_source = T, "_forward", T.make_source, T.parse_source
from ctrlc_core.losses import CTRLCCriterion
from ctrlc_core.model import build_model
val_size, repeats = int(sys.argv[1]), int(sys.argv[2])
cfg = T.apply_overrides(T.RECIPES["cpu-small"], [f"val_size={val_size}", "num_workers=0", "data=synthetic:1"])
torch.set_num_threads(max(1, cfg.threads))
class Log:
    def note(self, message): pass
sources = [make_source(parse_source(s), cfg.source_options()) for s in cfg.data]
val = T.build_val_set(cfg, sources, [], Log())
torch.manual_seed(0)
model = build_model(cfg.model_config()).eval()
crit = CTRLCCriterion(weights=cfg.loss_weights(), aux_loss=cfg.aux_loss)
dev = torch.device("cpu")
def forward_only():
    with torch.no_grad():
        for _, batch in val.batches(max(1, cfg.batch_size)):
            getattr(F, FORWARD)(model, batch, "fp32", dev)
T.validate_model(model, val, cfg, dev, crit)
forward_only()
passes, fwd, rest = [], [], []
real_forward = getattr(F, FORWARD)
with torch.no_grad():
    cached = [real_forward(model, batch, "fp32", dev) for _, batch in val.batches(max(1, cfg.batch_size))]
for _ in range(repeats):
    t = time.perf_counter(); T.validate_model(model, val, cfg, dev, crit); passes.append(time.perf_counter() - t)
    t = time.perf_counter(); forward_only(); fwd.append(time.perf_counter() - t)
    outs = iter(cached)  # the same pass with the forwards already done: what the metrics cost
    setattr(F, FORWARD, lambda *a, **k: next(outs))
    t = time.perf_counter(); T.validate_model(model, val, cfg, dev, crit); rest.append(time.perf_counter() - t)
    setattr(F, FORWARD, real_forward)
print(json.dumps({"n": len(val.samples), "layers": cfg.model_config().dec_layers, "pass_s": statistics.median(passes),
                  "forward_s": statistics.median(fwd), "rest_s": statistics.median(rest), "passes": passes}))
"""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repo", type=Path, default=REPO)
    ap.add_argument("--val-size", type=int, default=24)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    repo = args.repo.resolve()
    rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=repo, capture_output=True, text=True).stdout.strip()
    r = subprocess.run([sys.executable, "-c", CHILD, str(args.val_size), str(args.repeats)], cwd=repo,
                       capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(r.stderr.strip()[-500:])
    res = json.loads(r.stdout.strip().splitlines()[-1])
    print(f"# {datetime.now().strftime('%Y-%m-%d %H:%M')}  {machine()}")
    print(f"# checkout {repo} ({rev}); cpu-small, random init, {res['n']} synthetic validation samples, "
          f"{res['layers']} decoder layers, median of {args.repeats}")
    print(f"validation pass {res['pass_s']:.3f} s; its forwards alone {res['forward_s']:.3f} s; the pass with the "
          f"forwards done (losses, metrics of every layer) {res['rest_s']:.3f} s   "
          f"(passes: {', '.join(f'{t:.3f}' for t in res['passes'])})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
