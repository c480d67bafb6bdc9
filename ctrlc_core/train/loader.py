"""The training data of one rank: the sources of ``cfg.data`` mixed with their weights
(``data.sources.MixedDataset``), this rank's share of every epoch (``EpochSampler``) and a
DataLoader whose workers live for the whole run."""

from __future__ import annotations

import signal
from dataclasses import dataclass

import torch
from torch.utils.data import DataLoader

from ..data.dataset import collate
from ..data.sources import EpochSampler, MixedDataset, SourceError, make_source, parse_source
from .config import TrainConfig, TrainError


def _worker_init(_worker_id: int) -> None:
    """DataLoader workers: one torch thread (OpenCV runs serially, see :func:`epoch_batches`),
    and Ctrl-C is the training process's business."""
    torch.set_num_threads(1)
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def epoch_batches(loader: DataLoader):
    """``iter(loader)``. The first call forks the persistent workers, with OpenCV's thread pool
    switched off in this process meanwhile: the pool does not survive a fork (a worker that
    touches it can hang), and with 0 threads inherited the workers run OpenCV serially, never
    touching it. (Spawned workers avoid the fork but abort at exit in C++ static destructors.)"""
    if loader.num_workers == 0 or getattr(loader, "_iterator", None) is not None:
        return iter(loader)
    import cv2

    n = cv2.getNumThreads()
    cv2.setNumThreads(0)
    try:
        return iter(loader)
    finally:
        cv2.setNumThreads(n)



def make_sources(cfg: TrainConfig) -> list:
    """The sources of ``cfg.data`` (``data.sources.make_source``); raises :class:`TrainError`."""
    try:
        return [make_source(parse_source(s), cfg.source_options()) for s in cfg.data]
    except SourceError as err:
        raise TrainError(str(err)) from None


@dataclass
class TrainData:
    """What :func:`build_data` makes: the sources, the mixed dataset, this rank's sampler and
    DataLoader, the per-rank batch and the steps of one epoch."""

    sources: list
    dataset: MixedDataset
    sampler: EpochSampler
    loader: DataLoader
    per_rank: int
    epoch_size: int
    steps_per_epoch: int

    def close(self) -> None:
        """Stop the persistent DataLoader workers now (not at interpreter exit, where a worker
        busy prefetching can be torn down mid-sample)."""
        it = getattr(self.loader, "_iterator", None)
        if it is not None and hasattr(it, "_shutdown_workers"):
            it._shutdown_workers()
        self.loader._iterator = None


def build_data(cfg: TrainConfig, rank: int = 0, world: int = 1) -> TrainData:
    """The training data of rank ``rank`` of ``world``: sources mixed with their weights,
    ``batch_size / world`` images per batch, ``num_workers`` DataLoader workers kept for the
    whole run, forked by :func:`epoch_batches`. Raises :class:`TrainError`."""
    if cfg.batch_size % world:
        raise TrainError(f"batch_size {cfg.batch_size} (global) is not divisible by the {world} ranks")
    per_rank = cfg.batch_size // world
    sources = make_sources(cfg)
    epoch_size = cfg.epoch_size or sum(len(s) for s in sources if s.finite)
    if not epoch_size:
        raise TrainError("epoch_size=0 needs a finite source (list:PATH); set epoch_size")
    dataset = MixedDataset(sources, [parse_source(s).weight for s in cfg.data], epoch_size, cfg.dataset_options(), cfg.seed,
                           augment=cfg.augmentation(), line_dropout=cfg.line_dropout)
    sampler = EpochSampler(epoch_size, rank, world, cfg.seed)
    steps = len(sampler) // per_rank
    if steps < 1:
        raise TrainError(f"epoch_size {epoch_size} is smaller than one global batch ({cfg.batch_size})")
    workers = cfg.num_workers
    loader = DataLoader(dataset, batch_size=per_rank, sampler=sampler, num_workers=workers, collate_fn=collate,
                        drop_last=True, pin_memory=torch.cuda.is_available() and cfg.device != "cpu",
                        worker_init_fn=_worker_init if workers else None, persistent_workers=workers > 0,
                        generator=torch.Generator().manual_seed(cfg.seed))
    return TrainData(sources, dataset, sampler, loader, per_rank, epoch_size, steps)


__all__ = ["TrainData", "build_data", "epoch_batches", "make_sources"]
