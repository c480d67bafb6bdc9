"""A run folder on disk: its ``log.jsonl`` (written by :class:`RunLog`, read back by
:func:`read_log`, :func:`step_infos` and :func:`summarize_log`), its checkpoints (:func:`run_files`,
:func:`resume_path`, :func:`load_resume_config`). The previews beside them are ``previews.py``'s.

Log format: one JSON object per line, ``kind`` "start" (the resolved config, held-out panoramas,
world size, device, precision), "train" (every loss term per decoder layer, the total, both lrs,
images/s, data wait), "eval" (``val/...`` metrics), "checkpoint", "note", "resume", "stop"; each
with ``time`` (seconds since the epoch). A writer killed mid-line leaves a torn last line, which
the readers leave out and the next writer cuts off.
"""

from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path

import numpy as np

from ..jsonable import json_ready, read_jsonl
from .config import TrainConfig, TrainError, config_from_dict
from .events import StepInfo


def drop_torn_tail(path: Path) -> None:
    """A log whose writer was killed mid-line ends without a newline: cut that torn line off
    before appending, so that it never ends up inside the log (``read_jsonl`` refuses that)."""
    try:
        with open(path, "rb+") as fh:
            data = fh.read()
            if data and not data.endswith(b"\n"):
                fh.truncate(data.rfind(b"\n") + 1)
    except FileNotFoundError:
        pass


class RunLog:
    """Rank 0's JSONL log (appends; one object per line, flushed) and one-line notes."""

    def __init__(self, path: Path | None, echo):
        if path is not None:
            drop_torn_tail(path)
        self.fh = open(path, "a", encoding="utf-8") if path is not None else None
        self.echo = echo

    def write(self, kind: str, **fields) -> None:
        if self.fh is not None:
            self.fh.write(json.dumps(json_ready({"kind": kind, "time": time.time(), **fields}), allow_nan=False) + "\n")
            self.fh.flush()

    def note(self, message: str) -> None:
        self.write("note", message=message)
        if self.echo is not None:
            self.echo(message)

    def close(self) -> None:
        if self.fh is not None:
            self.fh.close()



def read_log(run_dir) -> list[dict]:
    """The rows of ``RUN_DIR/log.jsonl`` (a torn last line is left out)."""
    return read_jsonl(Path(run_dir) / "log.jsonl")


def step_infos(rows: list[dict]) -> list:
    """The ``StepInfo`` of every "train" row of a log (terms: the ``loss_*`` fields)."""
    start = next((r for r in rows if r.get("kind") == "start"), {})
    out = []
    for r in rows:
        if r.get("kind") != "train":
            continue
        terms = {k: float(v) for k, v in r.items() if k.startswith("loss_")}
        lrs = {k: float(r[k]) for k in ("lr", "lr_backbone") if k in r}
        out.append(StepInfo(int(r["step"]), int(r["epoch"]), int(r.get("step_in_epoch", 0)), int(start.get("steps_per_epoch", 0)),
                            float(r["loss"]), terms, lrs, float(r.get("images_per_s", math.nan)),
                            float(r.get("data_wait", math.nan)), int(start.get("world_size", 1))))
    return out


def resume_path(path: str | os.PathLike) -> Path:
    """A checkpoint file, or a run folder (its ``last.pth``)."""
    p = Path(path)
    return p / "last.pth" if p.is_dir() else p


def load_resume_config(path: str | os.PathLike, notes: list | None = None) -> TrainConfig:
    """The training config saved in a checkpoint (``train_config``), brought up to date by
    :func:`config_from_dict` (its one-line notes appended to ``notes``); raises TrainError."""
    p = resume_path(path)
    if not p.is_file():
        raise TrainError(f"`resume={path}`: no checkpoint at {p}")
    from ..model.official import read_checkpoint  # torch

    try:
        ckpt = read_checkpoint(p)
    except Exception as err:
        raise TrainError(f"`resume={p}`: not a readable checkpoint ({type(err).__name__})") from None
    if not isinstance(ckpt, dict) or "train_config" not in ckpt or "optimizer" not in ckpt:
        raise TrainError(f"`resume={p}`: not a training checkpoint of ctrlc train (no optimizer state)")
    return config_from_dict(ckpt["train_config"], notes)


def run_files(source: str | os.PathLike) -> tuple[Path, Path | None, Path | None]:
    """A run folder or a checkpoint file -> (checkpoint, log.jsonl, config.json): for a folder its
    ``best.pth`` (best validation horizon AUC; ``last.pth`` when there is none); for a file, the
    ``log.jsonl`` / ``config.json`` beside it. None where a file is absent; raises TrainError when
    there is no checkpoint."""
    p = Path(source)
    if p.is_dir():
        ckpt = next((p / n for n in ("best.pth", "last.pth") if (p / n).is_file()), None)
        if ckpt is None:
            raise TrainError(f"{p}: no best.pth or last.pth in this run folder")
    elif p.is_file():
        ckpt = p
    else:
        raise TrainError(f"{p}: no such run folder or checkpoint")
    log, config = ckpt.parent / "log.jsonl", ckpt.parent / "config.json"
    return ckpt, (log if log.is_file() else None), (config if config.is_file() else None)

def summarize_log(path: str | os.PathLike) -> dict:
    """The summary of a run's ``log.jsonl``: ``steps`` and ``epoch`` reached, ``images_seen``
    (steps x the global batch of the ``start`` row's config), ``wall_s`` (the sum over the run's
    segments, each from its ``start`` / ``resume`` row to its last row), ``images_per_s`` (median
    of the logged windows), ``final_train`` (the loss terms of the last ``train`` row, final
    decoder layer), ``best_val`` (the ``eval`` row with the highest ``val/horizon_auc``, keys
    without ``val/``), ``last_val``, ``evals``, ``notes`` (each ``note`` message once, e.g. the
    backbone's init) and ``stop`` (the reason of the last ``stop`` row, None if the log just ends).
    Raises OSError / ValueError for an unreadable log."""
    rows = read_jsonl(path)  # a torn last line (a run killed mid-write) is left out
    if not rows:
        raise ValueError(f"{path}: empty log")
    start = next((r for r in rows if r.get("kind") == "start"), None)
    batch = (start or {}).get("config", {}).get("batch_size")
    steps = max((int(r["step"]) for r in rows if "step" in r), default=0)
    epoch = max((int(r["epoch"]) for r in rows if "epoch" in r), default=0)
    wall, seg_t0, last_t = 0.0, None, None
    for r in rows:
        t = r.get("time")
        if t is None:
            continue
        if r.get("kind") in ("start", "resume"):
            if seg_t0 is not None:
                wall += last_t - seg_t0
            seg_t0 = t
        last_t = t
    if seg_t0 is not None:
        wall += last_t - seg_t0
    trains = [r for r in rows if r.get("kind") == "train"]
    evals = [r for r in rows if r.get("kind") == "eval" and "val/horizon_auc" in r]
    strip = lambda r: {k.removeprefix("val/"): v for k, v in r.items() if k.startswith("val/") or k in ("step", "epoch")}  # noqa: E731
    final = {}
    if trains:
        last = trains[-1]
        final = {k: last[k] for k in ("step", "loss", "loss_zvp", "loss_fovy", "loss_hl", "loss_vline_ce", "loss_hline_ce")
                 if k in last}
    stops = [r for r in rows if r.get("kind") == "stop"]
    return {
        "steps": steps, "epoch": epoch, "batch_size": batch,
        "images_seen": steps * int(batch) if batch else None,
        "wall_s": round(wall, 1),
        "images_per_s": float(np.median([r["images_per_s"] for r in trains])) if trains else None,
        "final_train": final,
        "best_val": strip(max(evals, key=lambda r: r["val/horizon_auc"])) if evals else None,
        "last_val": strip(evals[-1]) if evals else None,
        "evals": len(evals),
        "notes": list(dict.fromkeys(r["message"] for r in rows if r.get("kind") == "note")),  # once each
        "stop": stops[-1].get("reason") if stops else None,
    }


__all__ = ["RunLog", "drop_torn_tail", "load_resume_config", "read_log", "resume_path", "run_files", "step_infos",
           "summarize_log"]
