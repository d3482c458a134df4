"""Data parallelism on PyTorch's own engine: ``torchrun`` + ``torch.distributed`` + DDP.

``torchrun --nproc_per_node N -m leapbot_lite.cli train ...``: :func:`init_distributed` reads
torchrun's environment and joins the process group (NCCL on GPUs, Gloo on CPUs). Without it
every function here is the single-process case.
"""

from __future__ import annotations

import contextlib
import datetime
import logging
import os
from collections.abc import Iterator
from dataclasses import dataclass

import torch
import torch.distributed as dist
from torch import nn

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DistInfo:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1


LOCAL_ONLY_ENV = "LEAPBOT_LOCAL_ONLY"


@contextlib.contextmanager
def local_only() -> Iterator[None]:
    """Inside this block the trainer runs single-process even under ``torchrun`` (rank 0 builds
    the prerequisite stages alone); the process group is left untouched."""
    old = os.environ.get(LOCAL_ONLY_ENV)
    os.environ[LOCAL_ONLY_ENV] = "1"
    try:
        yield
    finally:
        if old is None:
            os.environ.pop(LOCAL_ONLY_ENV, None)
        else:
            os.environ[LOCAL_ONLY_ENV] = old


def init_distributed(device_type: str | None = None, timeout_s: float = 6 * 3600.0) -> DistInfo:
    """Join the process group described by ``torchrun``'s environment (no-op without it); the
    long timeout lets ranks wait at a barrier while rank 0 builds prerequisites."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1 or os.environ.get(LOCAL_ONLY_ENV):
        return DistInfo()
    rank, local_rank = int(os.environ["RANK"]), int(os.environ.get("LOCAL_RANK", "0"))
    if not dist.is_initialized():
        if device_type is None:
            device_type = "cuda" if torch.cuda.is_available() else "cpu"
        backend = "nccl" if device_type == "cuda" else "gloo"
        if device_type == "cuda":
            torch.cuda.set_device(local_rank)
        dist.init_process_group(backend, timeout=datetime.timedelta(seconds=timeout_s))
        log.info("joined process group: rank %d/%d (%s)", rank, world, backend)
    return DistInfo(rank, world, local_rank)


def barrier(info: DistInfo) -> None:
    if info.enabled:
        dist.barrier()


def all_reduce_sum(values: torch.Tensor, info: DistInfo) -> torch.Tensor:
    if not info.enabled:
        return values
    out = values.clone()
    dist.all_reduce(out, op=dist.ReduceOp.SUM)
    return out


def all_reduce_mean(values: torch.Tensor, info: DistInfo) -> torch.Tensor:
    """Mean of ``values`` over ranks (the input on one process)."""
    return all_reduce_sum(values, info) / info.world_size if info.enabled else values


def all_gather_objects(obj, info: DistInfo) -> list:
    """``[obj from rank 0, obj from rank 1, ...]`` (``[obj]`` on one process)."""
    if not info.enabled:
        return [obj]
    out = [None] * info.world_size
    dist.all_gather_object(out, obj)
    return out


def broadcast_object(obj, info: DistInfo):
    if not info.enabled:
        return obj
    box = [obj]
    dist.broadcast_object_list(box, src=0)
    return box[0]


class LossModule(nn.Module):
    """``forward(batch) = model.loss(batch)``: DDP syncs gradients only through ``forward``."""

    def __init__(self, model: nn.Module):
        super().__init__()
        self.model = model

    def forward(self, batch):
        return self.model.loss(batch)


def wrap_ddp(model: nn.Module, info: DistInfo, device: torch.device,
             find_unused_parameters: bool = False) -> nn.Module:
    """A :class:`LossModule` of ``model``, DDP-wrapped when distributed."""
    module = LossModule(model)
    if not info.enabled:
        return module
    from torch.nn.parallel import DistributedDataParallel as DDP

    ids = [device.index] if device.type == "cuda" else None
    return DDP(module, device_ids=ids, find_unused_parameters=find_unused_parameters)


def shutdown(info: DistInfo) -> None:
    if info.enabled and dist.is_initialized():
        dist.destroy_process_group()
