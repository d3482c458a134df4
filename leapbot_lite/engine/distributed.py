"""Data parallelism on PyTorch's own engine: ``torchrun`` + ``torch.distributed`` + DDP.

Launch any training command with ``torchrun --nproc_per_node N -m leapbot_lite.cli train ...``
(or ``torchrun --nproc_per_node N $(which leapbot) train ...``). ``torchrun`` sets ``RANK``,
``WORLD_SIZE``, ``LOCAL_RANK`` and ``MASTER_ADDR/PORT``; :func:`init_distributed` reads them
and joins the process group with NCCL on GPUs and Gloo on CPUs. Without those variables every
function here degrades to the single-process case.

The trainer calls ``model.loss(batch)``, but DDP only synchronises gradients for computation
that runs through its ``forward``; :class:`LossModule` is the one-line bridge.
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
    """Inside this block the trainer runs single-process even under ``torchrun``.

    Used by ``leapbot train`` to let rank 0 alone build prerequisite stages while the other
    ranks wait; the process group (if any) is left untouched.
    """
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
    """Join the process group described by ``torchrun``'s environment (no-op without it).

    The long default timeout lets ranks wait at a barrier while rank 0 builds prerequisites.
    """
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


def current() -> DistInfo:
    """The rank / world size of an already-initialised process group (or single-process)."""
    if dist.is_available() and dist.is_initialized() and not os.environ.get(LOCAL_ONLY_ENV):
        return DistInfo(
            dist.get_rank(), dist.get_world_size(), int(os.environ.get("LOCAL_RANK", "0"))
        )
    return DistInfo()


def barrier(info: DistInfo) -> None:
    if info.enabled:
        dist.barrier()


def all_reduce_mean(values: torch.Tensor, info: DistInfo) -> torch.Tensor:
    """Mean of ``values`` over ranks (the input on one process)."""
    if not info.enabled:
        return values
    out = values.clone()
    dist.all_reduce(out, op=dist.ReduceOp.SUM)
    return out / info.world_size


def all_reduce_sum(values: torch.Tensor, info: DistInfo) -> torch.Tensor:
    if not info.enabled:
        return values
    out = values.clone()
    dist.all_reduce(out, op=dist.ReduceOp.SUM)
    return out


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
    """``forward(batch) = model.loss(batch)``, so DDP's gradient hooks see the loss graph."""

    def __init__(self, model: nn.Module):
        super().__init__()
        self.model = model

    def forward(self, batch):
        return self.model.loss(batch)


def wrap_ddp(
    model: nn.Module, info: DistInfo, device: torch.device, find_unused_parameters: bool = False
) -> nn.Module:
    """A module whose ``forward(batch)`` returns ``model.loss(batch)``, DDP-wrapped when distributed."""
    module = LossModule(model)
    if not info.enabled:
        return module
    from torch.nn.parallel import DistributedDataParallel as DDP

    ids = [device.index] if device.type == "cuda" else None
    return DDP(module, device_ids=ids, find_unused_parameters=find_unused_parameters)


def shutdown(info: DistInfo) -> None:
    if info.enabled and dist.is_initialized():
        dist.destroy_process_group()
