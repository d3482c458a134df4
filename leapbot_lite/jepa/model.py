"""JEPA: context encoder + predictor, regressing the EMA target encoder's LayerNorm'd tokens.

One training step (V-JEPA ``app/vjepa/train.py``, re-implemented):

1. ``h = LN(f_target(x))`` on *all* tokens, without gradient (``F.layer_norm``, no affine);
2. ``z = f_context(x, keep=ctx)``: only the context tokens go through the context encoder;
3. ``p = g(z, ctx, tgt)``: the predictor fills in the target positions;
4. ``L = mean |p - h[tgt]|`` (V-JEPA's L1 regression, ``loss_exp = 1``), averaged over the
   mask generators, each of which has its own share of the batch;
5. optionally (``JEPAObjective.sigreg_weight`` > 0, not in the paper) ``+ w * SIGReg(s)``:
   LeJEPA's isotropy test on ``s``, the context encoder's mean-pooled embedding of every whole
   clip, standardised per channel over the batch (:func:`pooled_sigreg`).

After each optimiser step the target moves towards the context encoder,
``theta_bar <- m theta_bar + (1 - m) theta``, ``m`` rising linearly from ``ema.start`` to
``ema.end`` (V-JEPA's momentum schedule). Frames enter as uint8 ``(b, t, H, W, 3)`` or float
``(b, t, 3, H, W)`` already normalised (:func:`preprocess`).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from leapbot_lite.config import ConfigError, check
from leapbot_lite.engine.optim import ema_step
from leapbot_lite.jepa.masks import MaskConfig, sample_mask_set
from leapbot_lite.jepa.vit import Encoder, JEPAConfig, Predictor, gather_tokens

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def preprocess(frames: torch.Tensor, cfg: JEPAConfig, field_name: str = "frames") -> torch.Tensor:
    """uint8 (b, t, H, W, 3) -> float (b, t, 3, H, W) normalised (ImageNet mean/std).

    A clip shorter than the tubelet is repeated in time (as transformers' V-JEPA 2 does).
    """
    if isinstance(frames, np.ndarray):
        frames = torch.from_numpy(frames)
    check(isinstance(frames, torch.Tensor), field_name, "a uint8 tensor or array", type(frames))
    check_clips(frames, field_name, "uint8 (0..255 RGB)")
    _, t, h, w, _ = frames.shape
    s = cfg.image_size
    check((h, w) == (s, s), f"{field_name}.shape[2:4]", f"({s}, {s}) (JEPAConfig.image_size)",
          (h, w))
    if t % cfg.tubelet:
        check(t < cfg.tubelet, f"{field_name}.shape[1]",
              f"a multiple of tubelet={cfg.tubelet} (or 1 frame)", t)
        frames = frames.repeat_interleave(cfg.tubelet // t, dim=1)
    return normalise(frames)


def check_clips(x: torch.Tensor, name: str, dtype: str, hint: str = "") -> None:
    """Raise unless ``x`` is uint8 ``(B, T, H, W, 3)`` (``dtype``: the expected dtype's text)."""
    check(x.dtype == torch.uint8, f"{name}.dtype", dtype, x.dtype)
    check(x.ndim == 5, f"{name}.shape", "(B, T, H, W, 3)", tuple(x.shape))
    if x.shape[-1] != 3 and x.shape[2] == 3:
        raise ConfigError(f"{name}.shape: expected channels last (B, T, H, W, 3), got "
                          f"{tuple(x.shape)} (channels first?{hint})")
    check(x.shape[-1] == 3, f"{name}.shape[-1]", "3 (RGB)", x.shape[-1])


def normalise(frames: torch.Tensor) -> torch.Tensor:
    """uint8 (b, t, H, W, 3) -> float (b, t, 3, H, W), ImageNet mean/std."""
    x = frames.permute(0, 1, 4, 2, 3).float().div_(255.0)
    mean = torch.tensor(IMAGENET_MEAN, device=x.device).view(1, 1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD, device=x.device).view(1, 1, 3, 1, 1)
    return (x - mean) / std


@dataclass
class EMAConfig:
    """Momentum schedule of the target encoder: linear from ``start`` to ``end``."""

    start: float = 0.996
    end: float = 1.0

    def __post_init__(self):
        check(0.0 <= self.start <= self.end <= 1.0, "ema", "0 <= start <= end <= 1",
              (self.start, self.end))


@dataclass
class JEPAObjective:
    """Everything about the masked objective that is not the architecture."""

    mask: MaskConfig = field(default_factory=MaskConfig)
    ema: EMAConfig = field(default_factory=EMAConfig)
    seed: int = 0
    sigreg_weight: float = 0.0  # weight of pooled_sigreg in the loss (not in the paper), 0 = off


def standardise(z: torch.Tensor) -> torch.Tensor:
    """(b, d) -> (b, d): every channel to mean 0, variance 1 over the batch."""
    return (z - z.mean(0)) / (z.var(0) + 1e-4).sqrt()


def pooled_sigreg(encoder: nn.Module, x: torch.Tensor, sigreg, step: int) -> torch.Tensor:
    """SIGReg (``isae.sigreg.SIGReg``) of the standardised mean-pooled embeddings of clips ``x``
    (b, t, 3, H, W). Standardised, the statistic does not depend on the embedding's scale (for
    channel variances well above the 1e-4 floor), so an embedding far wider than N(0, I) does
    not saturate it, as it does the raw embedding's, whose gradient then vanishes."""
    return sigreg(standardise(encoder(x).mean(1)), step=step)


class JEPA(nn.Module):
    """Context encoder, EMA target encoder and predictor; ``loss(batch)`` for the Trainer."""

    def __init__(self, cfg: JEPAConfig, objective: JEPAObjective | None = None):
        super().__init__()
        self.cfg = cfg
        self.objective = objective or JEPAObjective()
        self.encoder = Encoder(cfg)
        self.predictor = Predictor(cfg)
        self.target_encoder = copy.deepcopy(self.encoder)
        self.target_encoder.requires_grad_(False)
        self._step = 0
        self.momentum = self.objective.ema.start
        if self.objective.sigreg_weight > 0:
            from leapbot_lite.isae.sigreg import SIGReg, SIGRegConfig

            self.sigreg = SIGReg(SIGRegConfig(num_slices=256, seed=self.objective.seed))

    def on_step_start(self, step: int, total_steps: int) -> None:
        self._step = int(step)  # masks are drawn from (seed, step): same data on resume

    @torch.no_grad()
    def after_optimizer_step(self, step: int, total_steps: int) -> None:
        e = self.objective.ema
        frac = min(1.0, (step + 1) / max(total_steps, 1))
        self.momentum = e.start + (e.end - e.start) * frac
        ema_update(self.target_encoder, self.encoder, self.momentum)
        self._step = int(step) + 1

    def inputs(self, batch) -> torch.Tensor:
        """The clip tensor of a batch: dict with ``"video"`` or a tensor; -> (b, t, 3, H, W)."""
        x = batch["video"] if isinstance(batch, dict) else batch
        device = next(self.parameters()).device
        if x.dtype == torch.uint8:
            x = preprocess(x.to(device), self.cfg, "batch['video']")
        return x.to(device)

    @torch.no_grad()
    def targets(self, x: torch.Tensor) -> torch.Tensor:
        """h = LN(f_target(x)) over all tokens: (b, n, d), no gradient."""
        h = self.target_encoder(x)
        return F.layer_norm(h, (h.shape[-1],))

    def loss(self, batch) -> tuple[torch.Tensor, dict[str, float]]:
        x = self.inputs(batch)
        b = x.shape[0]
        grid = self.encoder.grid_for(x.shape[1], x.shape[3], x.shape[4])
        rng = np.random.default_rng([self.objective.seed, self._step])
        h = self.targets(x)
        total, terms = 0.0, {}
        parts = sample_mask_set(rng, b, grid, self.objective.mask)
        for i, (sl, m) in enumerate(parts):
            ctx, tgt = m.ctx.to(x.device), m.tgt.to(x.device)
            z = self.encoder(x[sl], keep=ctx)  # (b_i, n_c, d)
            p = self.predictor(z, ctx, tgt, grid)  # (b_i, n_t, d)
            li = (p - gather_tokens(h[sl], tgt)).abs().mean()
            total = total + li / len(parts)
            terms[f"l1_mask{i}"] = float(li.detach())
            terms[f"ctx_frac{i}"] = ctx.shape[1] / h.shape[1]
        if self.objective.sigreg_weight > 0:
            r = pooled_sigreg(self.encoder, x, self.sigreg, self._step)
            total = total + self.objective.sigreg_weight * r
            terms["pooled_sigreg"] = float(r.detach())
        terms["momentum"] = float(self.momentum)
        self._step += 1  # advanced again by the hooks when the Trainer calls them
        return total, terms


@torch.no_grad()
def ema_update(target: nn.Module, online: nn.Module, m: float) -> None:
    """theta_bar <- m * theta_bar + (1 - m) * theta for the online encoder's *trainable* tensors
    (frozen base weights under LoRA stay untouched)."""
    for pt, po in zip(target.parameters(), online.parameters()):
        if po.requires_grad:
            ema_step(pt, po, m)
