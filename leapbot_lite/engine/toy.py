"""``toy-regression``: a demonstration stage for the engine's tests (not part of the paper).

A small MLP (with dropout, so resume exactness covers the RNG) regresses a fixed random
nonlinear function of Gaussian inputs, through presets, the Trainer, checkpoints, ``--resume``,
``--set`` and DDP: ``leapbot train toy-regression --out /tmp/toy --steps 50 --json``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import nn

from leapbot_lite.config import check
from leapbot_lite.engine.train_config import TrainConfig, preset_row

# per scale: the model, the data and the TrainConfig fields (TrainConfig's defaults otherwise)
_TOY_TRAIN = dict(steps=40, batch_size=16, lr=3e-3, warmup_steps=4, ema_decay=0.9, ckpt_every=10,
                  eval_every=20)
PRESETS = {
    "toy": dict(model=dict(), data=dict(), train=_TOY_TRAIN),
    "small": dict(model=dict(hidden=128), data=dict(n_train=4096, n_eval=512),
                  train={**_TOY_TRAIN, "steps": 500, "batch_size": 64, "ckpt_every": 100,
                         "eval_every": 100}),
    "paper": dict(model=dict(hidden=512), data=dict(n_train=65536, n_eval=4096),
                  train={**_TOY_TRAIN, "steps": 5000, "batch_size": 256, "warmup_steps": 500,
                         "ckpt_every": 1000, "eval_every": 1000}),
}


@dataclass
class ToyModelConfig:
    dim: int = 8  # input width
    hidden: int = 32
    dropout: float = 0.1

    def __post_init__(self):
        for name in ("dim", "hidden"):
            check(getattr(self, name) >= 1, name, ">= 1", getattr(self, name))
        check(0 <= self.dropout < 1, "dropout", "in [0, 1)", self.dropout)


@dataclass
class ToyRegressionConfig:
    model: ToyModelConfig = field(default_factory=ToyModelConfig)
    train: TrainConfig = field(default_factory=lambda: TrainConfig(**_TOY_TRAIN))
    n_train: int = 256
    n_eval: int = 64
    noise: float = 0.05  # target noise std
    data_seed: int = 0

    def __post_init__(self):
        for name in ("n_train", "n_eval"):
            check(getattr(self, name) >= 1, name, ">= 1", getattr(self, name))

    @classmethod
    def preset(cls, scale: str) -> ToyRegressionConfig:
        p = preset_row(PRESETS, scale)
        return cls(ToyModelConfig(**p["model"]), p["train"], **p["data"])


class RegressionDataset:
    """``{"x": (dim,), "y": ()}``, ``y = sin(x @ w1) @ w2 + noise``, ``w1 ~ N(0, 1/dim)``."""

    def __init__(self, n: int, dim: int, noise: float, seed: int):
        g = torch.Generator().manual_seed(seed)
        w = torch.Generator().manual_seed(12345)  # the function is the same for every split
        w1 = torch.randn(dim, dim, generator=w) / dim**0.5
        w2 = torch.randn(dim, generator=w)
        self.x = torch.randn(n, dim, generator=g)
        self.y = torch.sin(self.x @ w1) @ w2 + noise * torch.randn(n, generator=g)

    def __len__(self) -> int:
        return len(self.x)

    def __getitem__(self, i: int) -> dict:
        return {"x": self.x[i], "y": self.y[i]}


class ToyRegressor(nn.Module):
    """MLP ``(b, dim) -> (b,)``; ``loss`` is the mean squared error (+ its RMSE as a metric)."""

    def __init__(self, dim: int, hidden: int, dropout: float):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(dim, hidden), nn.GELU(), nn.Dropout(dropout),
                                 nn.LayerNorm(hidden), nn.Linear(hidden, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x).squeeze(-1)

    def loss(self, batch: dict) -> tuple[torch.Tensor, dict]:
        mse = ((self(batch["x"]) - batch["y"]) ** 2).mean()
        return mse, {"mse": mse.detach(), "rmse": mse.detach().sqrt()}


def config(scale: str) -> ToyRegressionConfig:
    return ToyRegressionConfig.preset(scale)


def build(ctx) -> dict:
    c: ToyRegressionConfig = ctx.config
    ctx.seed()
    m = c.model
    model = ToyRegressor(m.dim, m.hidden, m.dropout)
    train = RegressionDataset(c.n_train, m.dim, c.noise, c.data_seed)
    evald = RegressionDataset(c.n_eval, m.dim, c.noise, c.data_seed + 1)
    return ctx.fit(model, train, c, eval_dataset=evald).summary()
