"""Optimiser, learning-rate schedule and weight EMA shared by every training stage.

The paper (appendix, training hyper-parameters): AdamW (lr 1e-4, weight decay 0.05, betas
0.9 / 0.95), cosine schedule with linear warm-up (5k steps), gradient clipping at norm 1.0.
Weight decay goes on matrices only (``ndim >= 2``), unless the model gives its own groups::

    model.optim_groups() -> list[dict(params=[...], lr_scale=1.0, weight_decay=None | float)]

(e.g. LoRA adapters with a 10x learning rate). Frozen parameters are never optimised.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from leapbot_lite.config import check


def trainable_parameters(model: nn.Module) -> list[tuple[str, nn.Parameter]]:
    return [(n, p) for n, p in model.named_parameters() if p.requires_grad]


def param_groups(model: nn.Module, weight_decay: float) -> list[dict]:
    """AdamW parameter groups (with ``lr_scale`` and ``name``): decay on matrices, none on
    vectors, or ``model.optim_groups()``. Groups without trainable parameters are dropped."""
    if hasattr(model, "optim_groups"):
        groups = []
        seen: set[int] = set()
        for i, g in enumerate(model.optim_groups()):
            params = [p for p in g["params"] if p.requires_grad]
            ids = [id(p) for p in params]
            ok = len(set(ids)) == len(ids) and seen.isdisjoint(ids)
            check(ok, f"optim_groups[{i}]", "each parameter in one group", "a repeat")
            seen.update(ids)
            wd = g.get("weight_decay")
            groups.append({"params": params, "lr_scale": float(g.get("lr_scale", 1.0)),
                           "weight_decay": weight_decay if wd is None else float(wd),
                           "name": g.get("name", f"group{i}")})
        missing = [n for n, p in trainable_parameters(model) if id(p) not in seen]
        check(not missing, "optim_groups", "every trainable parameter in a group", missing[:5])
    else:
        named = trainable_parameters(model)
        decay = [p for _, p in named if p.ndim >= 2]
        no_decay = [p for _, p in named if p.ndim < 2]
        groups = [
            {"params": decay, "lr_scale": 1.0, "weight_decay": weight_decay, "name": "decay"},
            {"params": no_decay, "lr_scale": 1.0, "weight_decay": 0.0, "name": "no_decay"},
        ]
    groups = [g for g in groups if g["params"]]
    check(bool(groups), "model", "at least one parameter with requires_grad=True", "none")
    return groups


def build_optimizer(model: nn.Module, lr: float, weight_decay: float, betas: tuple[float, float],
                    eps: float = 1e-8) -> torch.optim.AdamW:
    groups = param_groups(model, weight_decay)
    for g in groups:
        g["lr"] = lr * g["lr_scale"]
    # foreach=False: the single-tensor path gives the same bits however parameters are grouped
    return torch.optim.AdamW(groups, lr=lr, betas=betas, eps=eps, foreach=False)


def cosine_lr_factor(step: int, total_steps: int, warmup_steps: int, min_lr_ratio: float) -> float:
    """Multiplier of the base learning rate at 0-based step ``step``: linear warm-up
    ``(step + 1) / warmup``, then cosine decay from 1 to ``min_lr_ratio``."""
    if step < warmup_steps:
        return (step + 1) / warmup_steps
    span = max(1, total_steps - warmup_steps)
    progress = min(1.0, (step - warmup_steps) / span)
    return min_lr_ratio + (1.0 - min_lr_ratio) * 0.5 * (1.0 + math.cos(math.pi * progress))


class CosineSchedule:
    """Sets every group's ``lr = base_lr * lr_scale * cosine_lr_factor(step)``."""

    def __init__(self, optimizer: torch.optim.Optimizer, base_lr: float, total_steps: int,
                 warmup_steps: int, min_lr_ratio: float = 0.0):
        self.optimizer, self.base_lr = optimizer, base_lr
        self.total_steps, self.warmup_steps = total_steps, warmup_steps
        self.min_lr_ratio = min_lr_ratio
        self.step_count = 0

    def apply(self, step: int) -> float:
        """Set the learning rate for optimiser step ``step``; returns the base group's lr."""
        self.step_count = step
        factor = cosine_lr_factor(step, self.total_steps, self.warmup_steps, self.min_lr_ratio)
        for g in self.optimizer.param_groups:
            g["lr"] = self.base_lr * g.get("lr_scale", 1.0) * factor
        return self.base_lr * factor

    def state_dict(self) -> dict:
        return {"step": self.step_count, "base_lr": self.base_lr, "total_steps": self.total_steps,
                "warmup_steps": self.warmup_steps, "min_lr_ratio": self.min_lr_ratio}

    def load_state_dict(self, state: dict) -> None:
        self.step_count = int(state["step"])


@torch.no_grad()
def ema_step(average: torch.Tensor, value: torch.Tensor, m: float) -> None:
    """theta_bar <- m * theta_bar + (1 - m) * theta, in place on ``average`` (the one EMA
    update: :class:`EMA` and the JEPA target encoder's ``ema_update``)."""
    average.mul_(m).add_(value.detach(), alpha=1.0 - m)


class EMA:
    """Exponential moving average of a model's floating-point state (integer buffers are
    copied), for the final ``ema.safetensors``; the training model is untouched."""

    def __init__(self, model: nn.Module, decay: float):
        check(0.0 < decay < 1.0, "ema_decay", "in (0, 1)", decay)
        self.decay = decay
        self.shadow = {k: v.detach().clone() for k, v in model.state_dict().items()
                       if isinstance(v, torch.Tensor)}

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        for k, v in model.state_dict().items():
            if k not in self.shadow:
                continue
            e = self.shadow[k]
            if e.is_floating_point():
                ema_step(e, v, self.decay)
            else:
                e.copy_(v)

    def state_dict(self) -> dict[str, torch.Tensor]:
        return self.shadow

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        missing = sorted(set(self.shadow) - set(state))
        check(not missing, "ema", "every model tensor in the EMA state", f"missing {missing[:5]}")
        for k in self.shadow:
            self.shadow[k].copy_(state[k])
