"""Where a training process runs: its place in a ``torchrun`` group and its device.

One process per device; ``torchrun`` sets RANK / WORLD_SIZE / LOCAL_RANK and the training loop then
wraps the network in DistributedDataParallel (SyncBatchNorm on GPUs). A single process needs none
of it: :class:`Dist` is then rank 0 of 1 and every function here is a no-op.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist

from harpnext.errors import InputError
from harpnext.evaluation.metrics import ConfusionMeter


@dataclass
class Dist:
    """This process's rank, the group size and its local GPU index."""

    rank: int = 0
    world: int = 1
    local_rank: int = 0

    @property
    def enabled(self) -> bool:
        return self.world > 1

    @property
    def main(self) -> bool:
        """True on the one process that writes files and reports progress."""
        return self.rank == 0


def init_distributed(device: str) -> Dist:
    """Join the torchrun process group when WORLD_SIZE > 1 (NCCL on CUDA, gloo on CPU)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return Dist()
    rank, local = int(os.environ.get("RANK", "0")), int(os.environ.get("LOCAL_RANK", "0"))
    use_cuda = (torch.cuda.is_available() and device in ("auto", "cuda")) or device.startswith("cuda")
    if not dist.is_initialized():
        dist.init_process_group(backend="nccl" if use_cuda else "gloo")
    if use_cuda:
        torch.cuda.set_device(local)
    return Dist(rank, world, local)


def shutdown_distributed(d: Dist) -> None:
    """Leave the process group joined by :func:`init_distributed`."""
    if d.enabled and dist.is_initialized():
        dist.destroy_process_group()


def pick_device(name: str, d: Dist) -> torch.device:
    """The device of this process: ``auto`` is CUDA when present; under torchrun, the local GPU."""
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda" and d.enabled:
        return torch.device("cuda", d.local_rank)
    try:
        device = torch.device(name)
    except RuntimeError as exc:
        raise InputError(f"unknown device {name!r} ({exc})") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise InputError("device cuda asked for, but torch sees no CUDA device")
    return device


def wrap_model(model: torch.nn.Module, d: Dist, device: torch.device) -> torch.nn.Module:
    """``model`` under DistributedDataParallel when several processes train (else ``model``)."""
    if not d.enabled:
        return model
    if device.type == "cuda":  # SyncBatchNorm runs on GPUs only; CPU ranks keep per-rank statistics
        model = torch.nn.SyncBatchNorm.convert_sync_batchnorm(model)
    return torch.nn.parallel.DistributedDataParallel(
        model, device_ids=[device.index] if device.type == "cuda" else None
    )


def sum_confusion(meter: ConfusionMeter, d: Dist, device: torch.device) -> None:
    """Sum every rank's confusion matrix into ``meter`` (in place)."""
    if d.enabled:
        m = meter.matrix.to(device)
        dist.all_reduce(m)
        meter.matrix = m.cpu()
