"""Speed, bf16 agreement and memory of CTRL-C inference (issue: inference API and CLI).

    .venv/bin/python bench/bench_model.py                   # everything
    .venv/bin/python bench/bench_model.py --only forward    # forward timings only
    .venv/bin/python bench/bench_model.py --only agree      # fp32 vs bf16 on York Urban
    .venv/bin/python bench/bench_model.py --only cli        # peak RSS and CLI time per image

forward: the paper model (resnet50, 512x512, 512 valid lines, batch 1), random init with seed 0,
eval mode, forward only, ``torch.inference_mode``. Variants run interleaved (one call of each in
turn) after warm-up, so a change of machine load hits all of them alike; medians and minima.

agree: the same network through ``Calibrator`` in fp32, in the bf16 fast path and in ``mixed`` on
the York Urban images, or on any folder given with ``--images`` (searched recursively; same
preprocessed inputs for all). A random-init network is too sensitive to show agreement (its outputs
move as much under half a grey level of noise), so pass trained weights::

    .venv/bin/ctrlc train --config paper --data synthetic --batch-size 2 --max-minutes 12 --out /tmp/ctrlc_brief
    .venv/bin/python bench/bench_model.py --only agree --checkpoint /tmp/ctrlc_brief/last.pth

It reports horizon difference at the image
borders as a fraction of the image height, angle between the zenith VPs and between the up
vectors, pitch / roll / FoV differences. As a reference for how sensitive the
network is, the fp32 network is also run on the same inputs with the image changed by at most
half a grey level (uniform noise of +-0.5/255 before normalization: less than JPEG or 8-bit
re-quantization changes an image).

cli: peak RSS (``/usr/bin/time -v``) of ``ctrlc calibrate`` on one image with a paper-config
checkpoint (random init, our format, saved under /tmp), fp32 and bf16; wall time over the image
folder and over one image, so ``(T_folder - T_one) / (n - 1)`` is the time per image without the
start-up.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path

import numpy as np
import torch

from _common import REPO, machine, shared_data_dir
from ctrlc_core import calibrate as C
from ctrlc_core.fastpath import prepare_for_inference
from ctrlc_core.model.checkpoint import load_model, save_checkpoint
from ctrlc_core.preprocess import IMAGENET_STD, Prepared
from ctrlc_core.model import CTRLC, get_config


def cpu_features() -> str:
    try:
        flags = next(l for l in open("/proc/cpuinfo") if l.startswith("flags")).split()
    except (OSError, StopIteration):
        return "unknown"
    want = ("avx2", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile")
    return " ".join(f for f in want if f in flags) or "none of " + ",".join(want)


def header() -> None:
    print(f"date: {datetime.now().isoformat(timespec='seconds')}")
    print(f"machine: {machine()}")
    print(f"cpu features: {cpu_features()}; torch {torch.__version__}, threads {torch.get_num_threads()}, "
          f"mkldnn {torch.backends.mkldnn.is_available()}, cpu capability {torch.backends.cpu.get_cpu_capability()}")
    print(f"command: {' '.join([sys.executable] + sys.argv)}")


def paper_model(seed: int = 0) -> CTRLC:
    torch.manual_seed(seed)
    return CTRLC(get_config("paper")).eval()


# ---------------------------------------------------------------------------------------------
# forward
# ---------------------------------------------------------------------------------------------


def bench_forward(repeats: int, warmup: int) -> None:
    base = paper_model()
    g = torch.Generator().manual_seed(1)
    x = torch.randn(1, 3, 512, 512, generator=g)
    lines = torch.nn.functional.normalize(torch.randn(1, 512, 3, generator=g), dim=-1)
    mask = torch.ones(1, 512, dtype=torch.bool)
    bf16 = lambda: torch.autocast("cpu", dtype=torch.bfloat16)  # noqa: E731
    fp32 = contextlib.nullcontext
    variants = {
        # the network as written (official structure, SDPA attention, all decoder layers)
        "eager fp32 (model as is)": (base, fp32, dict()),
        "eager fp32, explicit attention (official path)": (base, fp32, dict(return_attention=True)),
        "eager bf16 autocast (model as is)": (base, bf16, dict()),
        # Calibrator's networks: folded BN, fused conv/ReLU/add, channels-last, SDPA, no padding mask
        "ours fp32 (Calibrator default)": (prepare_for_inference(base, "fp32"), fp32, dict(return_layers=False)),
        "ours bf16 fast path": (prepare_for_inference(base, "bf16"), bf16, dict(return_layers=False)),
        "ours mixed (bf16 backbone, fp32 transformer)": (prepare_for_inference(base, "mixed"), bf16, dict(return_layers=False)),
    }

    def run(net, ctx, kw):
        with torch.inference_mode(), ctx():
            return net(x, lines, mask, **kw)

    for net, ctx, kw in variants.values():
        for _ in range(warmup):
            run(net, ctx, kw)
    times = {k: [] for k in variants}
    load0 = os.getloadavg()[0]
    for _ in range(repeats):
        for k, (net, ctx, kw) in variants.items():
            t = time.perf_counter()
            run(net, ctx, kw)
            times[k].append(time.perf_counter() - t)
    load1 = os.getloadavg()[0]
    # the backbone alone, bf16 channels-last (the reference: ResNet50 0.067 s)
    fast = variants["ours bf16 fast path"][0]
    xc = x.contiguous(memory_format=torch.channels_last)
    with torch.inference_mode(), bf16():
        for _ in range(warmup):
            fast.backbone(xc)
        bb = []
        for _ in range(repeats):
            t = time.perf_counter()
            fast.backbone(xc)
            bb.append(time.perf_counter() - t)
    print(f"\n## forward, paper model, batch 1, 512x512, 512 lines: {repeats} interleaved runs after {warmup} "
          f"warm-up (load {load0:.2f} -> {load1:.2f})")
    print("| variant | median | min |\n| --- | --- | --- |")
    for k, v in times.items():
        print(f"| {k} | {np.median(v):.3f} s | {min(v):.3f} s |")
    print(f"| backbone only (ours, bf16, channels-last, fused) | {np.median(bb):.3f} s | {min(bb):.3f} s |")


# ---------------------------------------------------------------------------------------------
# agreement
# ---------------------------------------------------------------------------------------------


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return math.degrees(math.acos(min(1.0, abs(float(a @ b)) / (np.linalg.norm(a) * np.linalg.norm(b)))))


def _compare(a: C.Calibration, b: C.Calibration) -> dict:
    return {
        "horizon (fraction of H)": float(np.abs(a.horizon_px[:, 1] - b.horizon_px[:, 1]).max() / a.height),
        "zenith VP angle (deg)": _angle_deg(a.zenith_vp, b.zenith_vp),
        "up vector angle (deg)": _angle_deg(a.up, b.up),
        "pitch (deg)": abs(a.pitch_deg - b.pitch_deg),
        "roll (deg)": abs(a.roll_deg - b.roll_deg),
        "vfov (deg)": abs(a.vfov_deg - b.vfov_deg),
    }


def bench_agree(image_dir: Path, checkpoint: Path | None = None) -> None:
    files = sorted(p for p in image_dir.rglob("*") if p.suffix.lower() in (".jpg", ".jpeg", ".png"))
    if not files:
        print(f"\n## agreement: no images in {image_dir}, skipped")
        return
    base = load_model(str(checkpoint), None)[0] if checkpoint else paper_model()
    weights = f"checkpoint {checkpoint}" if checkpoint else "random init (seed 0)"
    c32 = C.Calibrator(base, precision="fp32")
    c16 = C.Calibrator(base, precision="bf16")
    cmx = C.Calibrator(base, precision="mixed")
    rng = np.random.default_rng(0)
    rows_bf16, rows_mixed, rows_noise = [], [], []
    for f in files:
        p = c32.prepare(f)
        a = c32.calibrate_prepared([p])[0]
        rows_bf16.append(_compare(a, c16.calibrate_prepared([p])[0]))
        rows_mixed.append(_compare(a, cmx.calibrate_prepared([p])[0]))
        noisy = Prepared(**{**p.__dict__})
        noise = rng.uniform(-0.5, 0.5, size=p.pixels.shape).astype(np.float32) / 255.0
        noisy.pixels = p.pixels + noise / IMAGENET_STD[:, None, None]
        rows_noise.append(_compare(a, c32.calibrate_prepared([noisy])[0]))
    print(f"\n## fp32 vs bf16 fast path, {base.config.backbone} model, {weights}, {len(files)} images of {image_dir}")
    print("target: horizon <= 0.001 H, zenith <= 0.1 deg\n")
    print("| quantity | bf16 max | bf16 median | mixed max | mixed median | reference: fp32 with +-0.5 grey level, max | median |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for k in rows_bf16[0]:
        b = np.array([r[k] for r in rows_bf16])
        m = np.array([r[k] for r in rows_mixed])
        n = np.array([r[k] for r in rows_noise])
        print(f"| {k} | {b.max():.4g} | {np.median(b):.4g} | {m.max():.4g} | {np.median(m):.4g} | {n.max():.4g} | {np.median(n):.4g} |")
    near_vertical = sum(1 for r in rows_bf16 if r["horizon (fraction of H)"] > 1)
    print(f"\n(images whose horizon border difference exceeds one image height: {near_vertical}; an untrained "
          f"network often predicts steep horizons whose border points are far outside the image)")


# ---------------------------------------------------------------------------------------------
# CLI: peak memory and time per image
# ---------------------------------------------------------------------------------------------


def _time_v(cmd: list[str]) -> tuple[float, float, int]:
    """-> (wall s, peak RSS MB, exit code) of ``/usr/bin/time -v cmd``."""
    tool = shutil.which("time") or "/usr/bin/time"
    t = time.perf_counter()
    res = subprocess.run([tool, "-v", *cmd], capture_output=True, text=True, cwd=REPO)
    wall = time.perf_counter() - t
    m = re.search(r"Maximum resident set size \(kbytes\): (\d+)", res.stderr)
    return wall, (int(m.group(1)) / 1024 if m else float("nan")), res.returncode


def bench_cli(image_dir: Path, keep: bool) -> None:
    files = sorted(p for p in image_dir.rglob("*") if p.suffix.lower() in (".jpg", ".jpeg", ".png"))
    if not files:
        print(f"\n## CLI: no images in {image_dir}, skipped")
        return
    if not Path("/usr/bin/time").exists() and shutil.which("time") is None:
        print("\n## CLI: /usr/bin/time not found (apt-get install time), skipped")
        return
    tmp = Path(tempfile.mkdtemp(prefix="ctrlc_bench_"))
    ckpt = tmp / "paper_random_seed0.pt"
    save_checkpoint(paper_model(), ckpt)
    cli = [sys.executable, "-m", "apps.cli", "calibrate"]
    print(f"\n## CLI (`{' '.join(cli[1:])}`), paper checkpoint {ckpt} (random init, our format), load "
          f"{os.getloadavg()[0]:.2f}")
    print("| run | wall | peak RSS | exit |\n| --- | --- | --- | --- |")
    one = {}
    for prec in ("fp32", "bf16"):
        cmd = cli + [str(files[0]), "--checkpoint", str(ckpt), "--precision", prec, "--json", str(tmp / f"one_{prec}.jsonl")]
        wall, rss, rc = _time_v(cmd)
        one[prec] = wall
        print(f"| one image, {prec}: `{' '.join(cmd[1:])}` | {wall:.2f} s | {rss:.0f} MB | {rc} |")
    for prec in ("fp32", "bf16"):
        cmd = cli + [str(image_dir), "--checkpoint", str(ckpt), "--precision", prec, "--no-progress",
                     "--json", str(tmp / f"all_{prec}.jsonl")]
        wall, rss, rc = _time_v(cmd)
        n = len(files)
        print(f"| {n} images, {prec}: `{' '.join(cmd[1:])}` | {wall:.2f} s = {wall / n:.3f} s/image; "
              f"without start-up {(wall - one[prec]) / max(1, n - 1):.3f} s/image | {rss:.0f} MB | {rc} |")
    cmd = cli + [str(image_dir), "--no-progress", "--json", str(tmp / "all_classical.jsonl")]
    wall, rss, rc = _time_v(cmd)
    print(f"| {len(files)} images, classical (no checkpoint): `{' '.join(cmd[1:])}` | {wall:.2f} s = "
          f"{wall / len(files):.3f} s/image | {rss:.0f} MB | {rc} |")
    if not keep:
        shutil.rmtree(tmp, ignore_errors=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", choices=("forward", "agree", "cli"), action="append",
                    help="run only these parts (repeatable)")
    ap.add_argument("--repeats", type=int, default=15, help="timed runs per variant (>= 10)")
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2, help="torch.set_num_threads (0: leave the default)")
    ap.add_argument("--images", type=Path, default=shared_data_dir() / "yud_train" / "images")
    ap.add_argument("--keep", action="store_true", help="keep the temporary checkpoint and outputs")
    ap.add_argument("--checkpoint", type=Path, help="agreement on these weights instead of a random-init paper model")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    header()
    parts = args.only or ["forward", "agree", "cli"]
    if "forward" in parts:
        bench_forward(max(1, args.repeats), args.warmup)
    if "agree" in parts:
        if args.images.is_dir():
            bench_agree(args.images, args.checkpoint)
        else:
            print(f"\n## agreement: {args.images} not found, skipped")
    if "cli" in parts:
        if args.images.is_dir():
            bench_cli(args.images, args.keep)
        else:
            print(f"\n## CLI: {args.images} not found, skipped")


if __name__ == "__main__":
    main()
