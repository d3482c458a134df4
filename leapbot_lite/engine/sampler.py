"""Deterministic, resumable data order: one seeded stream of indices shared by all ranks.

The stream concatenates per-epoch permutations ``randperm(n, seed + epoch)``; each optimiser
step takes the next ``batch_size`` indices (a batch may straddle epochs). The state is
``(epoch, pos)``. Every rank draws the same global batch and keeps its :func:`shard`, so 1 and
N processes see the same global batch at every step.
"""

from __future__ import annotations

import torch

from leapbot_lite.config import check

_STATE = ("n", "batch_size", "seed", "shuffle", "epoch", "pos")  # the first four must agree


class StepSampler:
    """Yields the global batch of dataset indices for each optimiser step."""

    def __init__(self, n: int, batch_size: int, seed: int, shuffle: bool = True):
        check(n > 0, "train_dataset", "a non-empty dataset", n)
        check(batch_size > 0, "batch_size", "> 0", batch_size)
        self.n, self.batch_size, self.seed, self.shuffle = n, batch_size, seed, shuffle
        self.epoch, self.pos = 0, 0
        self._perm = self._permutation(0)

    def _permutation(self, epoch: int) -> list[int]:
        if not self.shuffle:
            return list(range(self.n))
        g = torch.Generator().manual_seed(self.seed + epoch)
        return torch.randperm(self.n, generator=g).tolist()

    def next_batch(self) -> list[int]:
        out: list[int] = []
        while len(out) < self.batch_size:
            take = min(self.batch_size - len(out), self.n - self.pos)
            out += self._perm[self.pos : self.pos + take]
            self.pos += take
            if self.pos == self.n:
                self.epoch, self.pos = self.epoch + 1, 0
                self._perm = self._permutation(self.epoch)
        return out

    def state_dict(self) -> dict:
        return {k: getattr(self, k) for k in _STATE}

    def load_state_dict(self, state: dict) -> None:
        for key in _STATE[:4]:
            check(state[key] == getattr(self, key), f"sampler.{key}",
                  f"{getattr(self, key)!r} (this run)", f"{state[key]!r} in the checkpoint")
        self.epoch, self.pos = int(state["epoch"]), int(state["pos"])
        self._perm = self._permutation(self.epoch)


def shard(indices: list[int], micro_step: int, n_micro: int, rank: int, world: int) -> list[int]:
    """Indices of micro-batch ``micro_step`` (of ``n_micro``) on ``rank`` (of ``world``): the
    global batch splits into ``n_micro * world`` equal chunks, micro-step major."""
    m = len(indices) // (n_micro * world)
    start = (micro_step * world + rank) * m
    return indices[start : start + m]
