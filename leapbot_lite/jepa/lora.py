"""Stage I: LoRA on the frozen base encoder's attention projections (paper, "Training Paradigm").

``W x + b  ->  W x + b + (alpha / r) * B A x`` with ``A (r, d_in)`` Kaiming-uniform (as in
LoRA/peft) and ``B (d_out, r)`` zero, so the adapted encoder starts at the base encoder. Stage I
trains only ``A, B`` and the predictor, with the same JEPA objective. ``merge_lora`` folds
``W + (alpha / r) B A`` back into plain ``nn.Linear`` layers (the base state-dict names).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from leapbot_lite.config import ConfigError, check
from leapbot_lite.jepa.vit import Attention

LORA_TARGETS = ("qkv", "proj")  # attention projections of vit.Attention


# The presets, per scale. paper: the paper does not state rank/alpha; 16/32 is a common LoRA
# choice for ViTs.
PRESETS = {
    "toy": dict(rank=4, alpha=8.0),
    "small": dict(rank=8, alpha=16.0),
    "paper": dict(rank=16, alpha=32.0),
}


@dataclass
class LoRAConfig:
    rank: int = 8  # r
    alpha: float = 16.0  # scaling = alpha / r
    targets: tuple[str, ...] = LORA_TARGETS
    seed: int = 0  # initialisation of the A matrices

    def __post_init__(self):
        self.targets = tuple(self.targets)
        check(self.rank >= 1, "rank", ">= 1", self.rank)
        check(self.alpha > 0, "alpha", "> 0", self.alpha)
        check(len(self.targets) > 0 and set(self.targets) <= set(LORA_TARGETS), "targets",
              f"a non-empty subset of {LORA_TARGETS}", self.targets)

    @classmethod
    def preset(cls, scale: str) -> "LoRAConfig":
        check(scale in PRESETS, "scale", f"one of {tuple(PRESETS)}", scale)
        return cls(**PRESETS[scale])


class LoRALinear(nn.Module):
    """A frozen ``nn.Linear`` plus a trainable low-rank residual. x (..., d_in) -> (..., d_out)."""

    def __init__(self, base: nn.Linear, rank: int, alpha: float,
                 generator: torch.Generator | None = None):
        super().__init__()
        self.base = base
        self.base.requires_grad_(False)
        self.rank, self.scaling = rank, alpha / rank
        w = base.weight
        self.lora_A = nn.Parameter(torch.empty(rank, base.in_features, dtype=w.dtype, device=w.device))
        self.lora_B = nn.Parameter(torch.zeros(base.out_features, rank, dtype=w.dtype, device=w.device))
        if w.device.type != "meta":
            bound = 1.0 / math.sqrt(base.in_features)  # kaiming_uniform(a=sqrt(5)) bound
            with torch.no_grad():
                self.lora_A.uniform_(-bound, bound, generator=generator)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.base(x)
        return out + F.linear(F.linear(x, self.lora_A), self.lora_B) * self.scaling

    def merged(self) -> nn.Linear:
        """A plain ``nn.Linear`` with ``W + (alpha / r) B A`` (same bias)."""
        out = nn.Linear(self.base.in_features, self.base.out_features,
                        bias=self.base.bias is not None, device=self.base.weight.device,
                        dtype=self.base.weight.dtype)
        with torch.no_grad():
            out.weight.copy_(self.base.weight + (self.lora_B @ self.lora_A) * self.scaling)
            if self.base.bias is not None:
                out.bias.copy_(self.base.bias)
        return out


def _attention_modules(module: nn.Module):
    return [m for m in module.modules() if isinstance(m, Attention)]


def apply_lora(encoder: nn.Module, cfg: LoRAConfig) -> nn.Module:
    """Freeze ``encoder`` and wrap its attention projections in :class:`LoRALinear` (in place)."""
    encoder.requires_grad_(False)
    g = torch.Generator().manual_seed(cfg.seed)
    attns = _attention_modules(encoder)
    check(len(attns) > 0, "encoder", "a module with vit.Attention blocks", type(encoder).__name__)
    for attn in attns:
        for name in cfg.targets:
            layer = getattr(attn, name)
            if isinstance(layer, LoRALinear):
                raise ConfigError(f"encoder: LoRA already applied to {name!r}")
            setattr(attn, name, LoRALinear(layer, cfg.rank, cfg.alpha, generator=g))
    return encoder


def merge_lora(module: nn.Module) -> nn.Module:
    """Replace every :class:`LoRALinear` by its merged ``nn.Linear`` (in place); returns module."""
    for attn in _attention_modules(module):
        for name in LORA_TARGETS:
            layer = getattr(attn, name)
            if isinstance(layer, LoRALinear):
                setattr(attn, name, layer.merged())
    return module


def lora_parameter_names(module: nn.Module) -> list[str]:
    return [n for n, _ in module.named_parameters() if n.endswith(("lora_A", "lora_B"))]


def adapt_jepa(base, cfg: LoRAConfig):
    """A Stage I model from a trained base :class:`~leapbot_lite.jepa.model.JEPA`: the base
    EMA target encoder, frozen, with identical LoRA residuals in the online and target encoder;
    trainable: LoRA A/B + the base predictor."""
    model = copy.deepcopy(base)
    model.encoder.load_state_dict(base.target_encoder.state_dict())
    apply_lora(model.encoder, cfg)
    model.target_encoder = copy.deepcopy(model.encoder)
    model.target_encoder.requires_grad_(False)
    model.predictor.requires_grad_(True)
    model.lora_config = cfg
    return model
