"""How large a checkpoint's backbone features are, and how much the image can move its answer
(issue 24: why the demo network answers from its line tokens alone).

    .venv/bin/python bench/backbone_scale.py [CHECKPOINT ...] [--images 8]

Per checkpoint (default: the shipped demo network), on the first ``--images`` York Urban train
images at the network's input: whether its frozen norms are the identity; the standard deviation
and largest magnitude of the layer4 features F (what ``input_proj`` receives) over those images;
and the relative sensitivity ‖∂zvp_z/∂F‖·‖F‖ of the zenith VP's z component, with the image's
lines (median over the images: how far a relative change of the image features moves the answer,
whatever their scale). Then the same
after ``estimate_norm_statistics`` on those images (what ``norm_stats=auto`` does at the start of
a run). Prints a Markdown table with the machine.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO), str(REPO / "bench")]

from _common import machine  # noqa: E402

from ctrlc_core.data.formats import load_records  # noqa: E402
from ctrlc_core.data.records import loaded_record  # noqa: E402
from ctrlc_core.model.backbone import estimate_norm_statistics, norms_are_identity  # noqa: E402
from ctrlc_core.model.checkpoint import load_model  # noqa: E402
from ctrlc_core.model.shipped import shipped_checkpoint  # noqa: E402
from ctrlc_core.network_calibrator import Calibrator  # noqa: E402

SHARED = REPO.parent / "shared" / "data"


def measure(model, prepared) -> tuple[float, float, float]:
    """-> (layer4 feature std, max |.|, median relative sensitivity ‖∂zvp_z/∂F‖·‖F‖ of the zenith
    VP's z to the features F of each image, with its lines: what a relative change of the
    image features does to the answer, whatever their scale)."""
    images = torch.stack([torch.from_numpy(p.pixels) for p in prepared])
    with torch.no_grad():
        feats = model.backbone[0](images)[0]
    kept = []

    def keep(module, args, out):  # returns None: the output stays
        out[0].retain_grad()
        kept.append(out[0])

    hook = model.backbone[0].register_forward_hook(keep)
    sensitivity = []
    try:
        for p in prepared:
            kept.clear()
            out = model(torch.from_numpy(p.pixels)[None], torch.from_numpy(p.lines)[None], torch.from_numpy(p.mask)[None])
            model.zero_grad(set_to_none=True)
            out.zvp[0, 2].backward()
            f = kept[0]
            sensitivity.append(float(f.grad.double().norm() * f.detach().double().norm()))
    finally:
        hook.remove()
    return float(feats.std()), float(feats.abs().max()), float(np.median(sensitivity))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoints", nargs="*", type=Path)
    ap.add_argument("--images", type=int, default=8)
    args = ap.parse_args()
    _, recs = load_records(SHARED / "yud_train" / "gt.csv")
    print(f"{machine()}; {args.images} York Urban train images\n")
    print("| checkpoint | frozen norms | layer4 feature std | max | median ‖∂zvp_z/∂F‖·‖F‖ |")
    print("|---|---|---|---|---|")
    for path in args.checkpoints or [shipped_checkpoint()]:
        model = load_model(path)[0].eval()
        net = Calibrator(model)
        prepared = [net.prepare(loaded_record(r).image) for r in recs[:args.images]]
        identity = norms_are_identity(model.backbone[0])
        std, top, grad = measure(model, prepared)
        print(f"| {path} | {'identity' if identity else 'as saved'} | {std:.3g} | {top:.3g} | {grad:.2g} |")
        estimate_norm_statistics(model.backbone[0], torch.stack([torch.from_numpy(p.pixels) for p in prepared]))
        std, top, grad = measure(model, prepared)
        print(f"| {path} | estimated on these images | {std:.3g} | {top:.3g} | {grad:.2g} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
