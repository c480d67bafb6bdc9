"""This process's place in a run: rank, world size, device, and the collectives the engine
uses (mean over ranks, gather, barrier). Under ``torchrun`` (``WORLD_SIZE`` > 1) it initialises
the process group (gloo on CPU, nccl on CUDA) unless the caller did; alone, every collective is
the identity."""

from __future__ import annotations

import os

import torch
import torch.distributed as dist

from .config import TrainError


class Distributed:
    """rank, world, local rank and device of this process; initialises the process group under
    torchrun (``WORLD_SIZE`` > 1) unless the caller did; ``close`` undoes only what it did."""

    def __init__(self, device: str):
        self.own_group = False
        if not dist.is_initialized() and int(os.environ.get("WORLD_SIZE", "1")) > 1:
            cuda = device == "cuda" or (device == "auto" and torch.cuda.is_available())
            if cuda:
                torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", "0")))
            dist.init_process_group("nccl" if cuda else "gloo")
            self.own_group = True
        self.active = dist.is_initialized()
        self.rank = dist.get_rank() if self.active else 0
        self.world = dist.get_world_size() if self.active else 1
        self.local_rank = int(os.environ.get("LOCAL_RANK", self.rank))
        if device == "cuda" and not torch.cuda.is_available():
            raise TrainError("device cuda requested but CUDA is not available")
        use_cuda = device == "cuda" or (device == "auto" and torch.cuda.is_available())
        self.device = torch.device("cuda", self.local_rank % max(1, torch.cuda.device_count())) if use_cuda else torch.device("cpu")

    def all_reduce_mean(self, t: torch.Tensor) -> torch.Tensor:
        if self.active and self.world > 1:
            dist.all_reduce(t)
            t /= self.world
        return t

    def gather(self, obj) -> list:
        if not (self.active and self.world > 1):
            return [obj]
        out = [None] * self.world
        dist.all_gather_object(out, obj)
        return out

    def barrier(self) -> None:
        if self.active and self.world > 1:
            dist.barrier()

    def close(self) -> None:
        if self.own_group:
            dist.destroy_process_group()


__all__ = ["Distributed"]
