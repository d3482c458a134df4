"""Normalisation of actions and proprioception from the training episodes' statistics.

Flow matching corrupts data with unit Gaussian noise (appendix "Flow-Matching Objectives"), so
each dimension is z-scored, ``x_norm = (x - mean) / max(std, std_floor)``; action statistics use
the valid (un-padded) steps only. The statistics are buffers, saved with the weights.

Action representation (``PolicyConfig.actions``, not in the paper): ``"absolute"`` joint
targets, or ``"delta"``: ``a[:, :6] - s[:6]``, each target minus the current joint angles (the
gripper stays absolute), as openpi does for joint-space robots.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from leapbot_lite.config import check

STD_FLOOR = 1e-2
N_JOINTS = 6   # action / proprio dims 0..5 are joint angles; dim 6 is the gripper


def to_model_actions(actions: torch.Tensor, proprio: torch.Tensor, kind: str,
                     inverse: bool = False) -> torch.Tensor:
    """Raw chunk ``(..., H, 7)`` -> the represented chunk (``kind``: absolute | delta), or back
    with ``inverse``; ``proprio (..., 7)`` is the state the chunk starts from."""
    if kind == "absolute":
        return actions
    check(kind == "delta", "actions", "'absolute' or 'delta'", kind)
    out = actions.clone()
    if inverse:
        out[..., :N_JOINTS] += proprio[..., None, :N_JOINTS].to(actions)
    else:
        out[..., :N_JOINTS] -= proprio[..., None, :N_JOINTS].to(actions)
    return out


def from_model_actions(actions: torch.Tensor, proprio: torch.Tensor, kind: str) -> torch.Tensor:
    """Inverse of :func:`to_model_actions`."""
    return to_model_actions(actions, proprio, kind, inverse=True)


class Normalizer(nn.Module):
    """Per-dimension z-scoring of ``(..., D)`` tensors; buffers ``mean (D,)``, ``std (D,)``
    (floored)."""

    def __init__(self, dim: int, std_floor: float = STD_FLOOR):
        super().__init__()
        check(isinstance(dim, int) and dim > 0, "Normalizer.dim", "a positive int", dim)
        check(std_floor > 0, "Normalizer.std_floor", "> 0", std_floor)
        self.dim = dim
        self.std_floor = float(std_floor)
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("std", torch.ones(dim))

    @torch.no_grad()
    def fit(self, x: torch.Tensor, mask: torch.Tensor | None = None) -> "Normalizer":
        """Set mean/std from samples ``x (..., D)``; ``mask (...)`` bool selects valid rows."""
        x = torch.as_tensor(x, dtype=torch.float32)
        check(x.shape[-1] == self.dim, "Normalizer.fit x", f"last axis {self.dim}", tuple(x.shape))
        rows = x.reshape(-1, self.dim)
        if mask is not None:
            mask = torch.as_tensor(mask, dtype=torch.bool)
            check(tuple(mask.shape) == tuple(x.shape[:-1]), "Normalizer.fit mask",
                  f"shape {tuple(x.shape[:-1])}", tuple(mask.shape))
            rows = rows[mask.reshape(-1)]
        check(rows.shape[0] >= 2, "Normalizer.fit samples", ">= 2 valid rows", rows.shape[0])
        check(bool(torch.isfinite(rows).all()), "Normalizer.fit x", "finite values", "NaN/inf")
        self.mean.copy_(rows.mean(0))
        self.std.copy_(rows.std(0, unbiased=False).clamp_min(self.std_floor))
        return self

    def _check(self, x: torch.Tensor, name: str) -> None:
        check(x.shape[-1] == self.dim, name, f"last axis {self.dim}", tuple(x.shape))

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        self._check(x, "normalize x")
        return (x - self.mean.to(x)) / self.std.to(x)

    def unnormalize(self, x: torch.Tensor) -> torch.Tensor:
        self._check(x, "unnormalize x")
        return x * self.std.to(x) + self.mean.to(x)

    def to_dict(self) -> dict:
        return {"kind": "mean_std", "std_floor": self.std_floor,
                "mean": [float(v) for v in self.mean], "std": [float(v) for v in self.std]}

    @classmethod
    def from_dict(cls, d: dict) -> "Normalizer":
        check(d.get("kind") == "mean_std", "normalizer.kind", "'mean_std'", d.get("kind"))
        n = cls(len(d["mean"]), d.get("std_floor", STD_FLOOR))
        n.mean.copy_(torch.tensor(d["mean"], dtype=torch.float32))
        n.std.copy_(torch.tensor(d["std"], dtype=torch.float32))
        return n


@dataclass
class Normalizers:
    """The two normalisers a policy needs, fitted together from training windows."""

    action: Normalizer
    proprio: Normalizer

    @classmethod
    def fit(cls, actions: torch.Tensor, action_mask: torch.Tensor, proprio: torch.Tensor,
            std_floor: float = STD_FLOOR) -> "Normalizers":
        """``actions (M, H, 7)``, ``action_mask (M, H)`` bool, ``proprio (M, 7)``."""
        a = Normalizer(actions.shape[-1], std_floor).fit(actions, action_mask)
        p = Normalizer(proprio.shape[-1], std_floor).fit(proprio)
        return cls(a, p)

    def to_dict(self) -> dict:
        return {"action": self.action.to_dict(), "proprio": self.proprio.to_dict()}

    @classmethod
    def from_dict(cls, d: dict) -> "Normalizers":
        return cls(Normalizer.from_dict(d["action"]), Normalizer.from_dict(d["proprio"]))
