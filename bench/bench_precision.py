"""What ``--precision`` costs on this CPU and on an AVX2-only one: the bf16 fallback must be fp32.

For each CPU setting (this machine as it is; oneDNN and ATen capped to AVX2, which is what an
AVX2-only CPU is to torch: ``ONEDNN_MAX_CPU_ISA=AVX2 ATEN_CPU_CAPABILITY=avx2``), in a fresh
process each, the median forward time of one preprocessed 640x480 image (the demo scene):

* ``Calibrator(precision=P)`` for P in fp32, bf16, mixed: the precision that RAN is printed beside
  the one asked for (bf16 and mixed become fp32 without bf16 kernels);
* "eager bf16 autocast": the network as it is under ``torch.autocast("cpu", torch.bfloat16)``
  (what ``ctrlc train --precision bf16`` would run without the fallback), one run only.

    .venv/bin/python bench/bench_precision.py                  # the shipped cpu-small weights
    .venv/bin/python bench/bench_precision.py --model paper    # the paper architecture, random weights (slow)
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from datetime import datetime

from _common import REPO, machine

AVX2_ONLY = {"ONEDNN_MAX_CPU_ISA": "AVX2", "ATEN_CPU_CAPABILITY": "avx2"}


def child(model_name: str, repeats: int, eager: bool) -> dict:
    import torch

    from ctrlc_core.calibrate import Calibrator
    from ctrlc_core.data.demo_scene import load_demo_scene
    from ctrlc_core.model import CTRLC
    from ctrlc_core.model.checkpoint import load_model, shipped_checkpoint
    from ctrlc_core.precision import bf16_support

    if model_name == "shipped":
        model, _ = load_model(shipped_checkpoint())
    else:
        torch.manual_seed(0)
        model = CTRLC(model_name).eval()
    image = load_demo_scene().image
    out = {"capability": torch.backends.cpu.get_cpu_capability(), "bf16_support": bf16_support().reason, "rows": []}
    cals = {precision: Calibrator(model, precision=precision) for precision in ("fp32", "bf16", "mixed")}
    prepared = [cals["fp32"].prepare(image)]
    for cal in cals.values():
        for _ in range(3):  # warm-up (packs the weights, oneDNN's kernel cache)
            cal.calibrate_prepared(prepared)
    times = {precision: [] for precision in cals}
    for _ in range(repeats):  # interleaved, so that a change of load hits every precision alike
        for precision, cal in cals.items():
            t = time.perf_counter()
            cal.calibrate_prepared(prepared)
            times[precision].append(time.perf_counter() - t)
    out["rows"] = [{"asked": p, "ran": cal.precision, "median_s": statistics.median(times[p])} for p, cal in cals.items()]
    if eager:
        p = prepared[0]
        x = torch.from_numpy(p.pixels[None])
        lines, mask = torch.from_numpy(p.lines[None]), torch.from_numpy(p.mask[None])
        try:
            with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
                t = time.perf_counter()
                model(x, lines, mask)
                out["rows"].append({"asked": "eager bf16 autocast", "ran": "bf16", "median_s": time.perf_counter() - t})
        except RuntimeError as err:
            out["rows"].append({"asked": "eager bf16 autocast", "ran": f"error: {str(err).splitlines()[0][:90]}", "median_s": None})
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="shipped", help="'shipped' (the demo weights) or a config name, e.g. paper")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--no-eager", action="store_true", help="skip the eager bf16 autocast run (minutes on AVX2 for paper)")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(child(args.model, args.repeats, not args.no_eager)))
        return 0
    print(f"# {datetime.now().strftime('%Y-%m-%d %H:%M')}  {machine()}")
    print(f"# command: {' '.join(sys.argv)}; model {args.model}, 640x480 demo scene, median of {args.repeats} forwards (LSD excluded)")
    print("| CPU setting | torch capability | asked | ran | forward (s) |")
    print("|---|---|---|---|---|")
    for label, env in (("this CPU", {}), ("capped to AVX2", AVX2_ONLY)):
        cmd = [sys.executable, __file__, "--child", "--model", args.model, "--repeats", str(args.repeats)]
        cmd += ["--no-eager"] if args.no_eager else []
        r = subprocess.run(cmd, cwd=REPO, env={**os.environ, **env}, capture_output=True, text=True)
        if r.returncode != 0:
            print(f"| {label} | failed: {r.stderr.strip().splitlines()[-1] if r.stderr.strip() else r.returncode} | | | |")
            continue
        res = json.loads(r.stdout.strip().splitlines()[-1])
        for row in res["rows"]:
            t = "-" if row["median_s"] is None else f"{row['median_s']:.3f}"
            print(f"| {label} | {res['capability']} | {row['asked']} | {row['ran']} | {t} |")
        print(f"<!-- {label}: {res['bf16_support']} -->")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
