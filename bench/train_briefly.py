"""Train a CTRL-C model briefly on rendered scenes, to get weights that are not random.

    .venv/bin/python bench/train_briefly.py --minutes 12 --out /tmp/ctrlc_brief.pth
    .venv/bin/python bench/bench_model.py --only agree --checkpoint /tmp/ctrlc_brief.pth

A random-init network is so sensitive to its input that fp32 and bf16 cannot agree on it (see
docs/BENCHMARKS.md); this gives the agreement check weights shaped by the losses. It is NOT a
useful calibration model: a few hundred CPU steps on synthetic streets. The loop is the plain
DETR recipe: AdamW, lr 1e-4 (backbone 1e-5), weight decay 1e-4, gradient clipping 0.1, all the
CTRL-C losses on every decoder layer, the official data pipeline (``CalibrationDataset``).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import torch
from tqdm import tqdm

from ctrlc_core.model.checkpoint import save_checkpoint
from ctrlc_core.data.dataset import CalibrationDataset, DatasetOptions, collate
from ctrlc_core.data.formats import ImageRecord
from ctrlc_core.data.synthetic import render_scene
from ctrlc_core.losses import CTRLCCriterion
from ctrlc_core.model import build_model


def synthetic_records(folder: Path, n: int, size: tuple[int, int], seed0: int) -> list[ImageRecord]:
    """Render n scenes into folder as PNG; records carry their exact camera and true VPs."""
    records = []
    for i in tqdm(range(n), desc="render", unit="img"):
        sc = render_scene(seed=seed0 + i, width=size[0], height=size[1])
        path = folder / f"scene_{i:05d}.png"
        cv2.imwrite(str(path), sc.image[:, :, ::-1])
        records.append(ImageRecord(path, path.name, pitch=sc.pitch, roll=sc.roll, vfov=sc.vfov, focal_px=sc.focal_px,
                                   horizontal_vps=np.asarray(sc.horizontal_vps)))
    return records


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="paper")
    ap.add_argument("--minutes", type=float, default=12.0, help="training time budget")
    ap.add_argument("--scenes", type=int, default=400)
    ap.add_argument("--batch", type=int, default=2)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", type=Path, default=Path(tempfile.gettempdir()) / "ctrlc_brief.pth")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    torch.manual_seed(args.seed)
    torch.set_num_threads(args.threads)

    work = Path(tempfile.mkdtemp(prefix="ctrlc_scenes_"))
    records = synthetic_records(work, args.scenes, (640, 480), seed0=10_000)
    model = build_model(args.config)
    model.train()
    backbone = [p for n, p in model.named_parameters() if n.startswith("backbone") and p.requires_grad]
    rest = [p for n, p in model.named_parameters() if not n.startswith("backbone") and p.requires_grad]
    opt = torch.optim.AdamW([{"params": rest, "lr": 1e-4}, {"params": backbone, "lr": 1e-5}], weight_decay=1e-4)
    criterion = CTRLCCriterion()

    step, epoch, start, losses = 0, 0, time.time(), []
    bar = tqdm(desc="train", unit="step")
    while time.time() - start < args.minutes * 60:
        ds = CalibrationDataset(records, DatasetOptions(on_error="skip"), seed=epoch)
        loader = torch.utils.data.DataLoader(ds, batch_size=args.batch, shuffle=True, collate_fn=collate,
                                             generator=torch.Generator().manual_seed(epoch))
        for batch in loader:
            out = model(batch["image"], batch["lines"], batch["line_mask"], image_mask=batch["image_mask"])
            loss, terms = criterion(out, batch)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 0.1)
            opt.step()
            step += 1
            losses.append(loss.item())
            bar.update(1)
            bar.set_postfix(loss=f"{np.mean(losses[-20:]):.3f}", zvp=f"{float(terms['loss_zvp']):.3f}", fovy=f"{float(terms['loss_fovy']):.3f}")
            if time.time() - start >= args.minutes * 60:
                break
        epoch += 1
    bar.close()
    model.eval()
    save_checkpoint(model, args.out, train_note=f"train_briefly: {step} steps of batch {args.batch} on {args.scenes} synthetic scenes")
    first, last = np.mean(losses[:20]), np.mean(losses[-20:])
    print(f"trained {step} steps ({epoch} epochs started) in {(time.time() - start) / 60:.1f} min; "
          f"loss {first:.3f} (first 20 steps) -> {last:.3f} (last 20); saved {args.out}")


if __name__ == "__main__":
    main()
