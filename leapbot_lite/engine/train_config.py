"""The trainer's config (:class:`TrainConfig`, a training stage's ``cfg.train``) and the
result of ``fit`` (:class:`TrainResult`); semantics in :mod:`leapbot_lite.engine.trainer`."""

from __future__ import annotations

from dataclasses import dataclass, field

from torch import nn

from leapbot_lite.config import check

PRECISIONS = ("auto", "fp32", "bf16")
# TrainConfig fields that may change between a run and its resume without changing the result.
RESUME_IGNORED = ("ckpt_every", "keep_last", "eval_every", "eval_batch_size", "log_every", "device",
                  "num_workers")


@dataclass
class TrainConfig:
    steps: int  # optimiser steps
    batch_size: int  # global batch per optimiser step (all ranks, all micro-batches)
    lr: float = 1e-4  # peak learning rate (paper: 1e-4)
    weight_decay: float = 0.05  # AdamW decoupled decay on matrices (paper: 0.05)
    betas: tuple[float, float] = (0.9, 0.95)  # paper: beta1 0.9, beta2 0.95
    warmup_steps: int = 0  # linear warm-up (paper: 5k)
    min_lr_ratio: float = 0.0  # cosine decays to lr * min_lr_ratio
    grad_clip: float | None = 1.0  # max global grad norm (paper: 1.0); None disables
    ema_decay: float | None = None  # EMA of weights (None: off)
    grad_accum: int = 1  # micro-batches per optimiser step
    ckpt_every: int = 0  # checkpoint every K steps (0: only at the end)
    keep_last: int = 2  # checkpoints kept on disk
    eval_every: int = 0  # evaluate every K steps (0: only at the end, if eval data)
    eval_batch_size: int | None = None  # default: batch_size
    log_every: int = 1  # metrics.jsonl line every K steps (and the last one)
    precision: str = "auto"  # "auto" | "fp32" | "bf16"
    seed: int = 0
    shuffle: bool = True
    device: str = "auto"  # "auto" (cuda:LOCAL_RANK if available) | "cpu" | "cuda[:i]"
    find_unused_parameters: bool = False  # DDP option for models with conditionally unused params
    num_workers: int = 0  # DataLoader worker processes prefetching batches (0: in-process)

    def __post_init__(self):
        self.betas = tuple(self.betas)
        for name in ("steps", "batch_size", "grad_accum", "log_every", "keep_last"):
            v = getattr(self, name)
            check(isinstance(v, int) and v >= 1, name, "an int >= 1", v)
        for name in ("warmup_steps", "ckpt_every", "eval_every", "seed", "num_workers"):
            v = getattr(self, name)
            check(isinstance(v, int) and v >= 0, name, "an int >= 0", v)
        check(self.lr > 0, "lr", "> 0", self.lr)
        check(self.weight_decay >= 0, "weight_decay", ">= 0", self.weight_decay)
        check(len(self.betas) == 2 and all(0 <= b < 1 for b in self.betas), "betas",
              "two values in [0, 1)", self.betas)
        check(0 <= self.min_lr_ratio <= 1, "min_lr_ratio", "in [0, 1]", self.min_lr_ratio)
        check(self.grad_clip is None or self.grad_clip > 0, "grad_clip", "None or > 0",
              self.grad_clip)
        check(self.ema_decay is None or 0 < self.ema_decay < 1, "ema_decay", "None or in (0, 1)",
              self.ema_decay)
        check(self.batch_size % self.grad_accum == 0, "batch_size",
              f"a multiple of grad_accum={self.grad_accum}", self.batch_size)
        check(self.eval_batch_size is None or self.eval_batch_size >= 1, "eval_batch_size",
              "None or >= 1", self.eval_batch_size)
        check(self.precision in PRECISIONS, "precision", f"one of {PRECISIONS}", self.precision)
        check(self.device == "auto" or self.device.split(":")[0] in ("cpu", "cuda"), "device",
              "'auto', 'cpu' or 'cuda[:i]'", self.device)


def preset_row(table: dict, scale: str) -> dict:
    """A copy of the preset table row ``table[scale]``, its ``train`` dict as a TrainConfig."""
    check(scale in table, "scale", f"one of {tuple(table)}", scale)
    row = dict(table[scale])
    row["train"] = TrainConfig(**row["train"])
    return row


@dataclass
class TrainResult:
    steps: int
    final_loss: float
    history: list[dict] = field(default_factory=list)
    model: nn.Module | None = None
    final_eval: dict | None = None

    @property
    def losses(self) -> dict[str, float]:
        """Final value of every metric of the last logged step (the stage summary's ``losses``)."""
        if not self.history:
            return {}
        last = [h for h in self.history if "loss" in h][-1]
        skip = {"step", "lr", "grad_norm", "epoch", "wall_s"}
        return {k: v for k, v in last.items() if k not in skip and not k.startswith("eval/")}

    def summary(self) -> dict:
        """The JSON-able part a training stage returns: steps, final_loss, losses, eval."""
        return {"steps": self.steps, "final_loss": self.final_loss, "losses": self.losses,
                "eval": self.final_eval}
