"""V-JEPA multi-block masking: spatial target blocks extended over time, context = the rest.

For each sample, ``n_blocks`` rectangles of about ``scale`` of the ``h x w`` patch grid (aspect
ratio log-uniform in ``aspect``) are drawn; their union, repeated over all ``t'`` tubelet
steps, is the *target* set, its complement the *context* set, so the two are disjoint by
construction (V-JEPA's "tube" masking, short- and long-range generators as separate specs).

Placement: with the corner drawn only where the block fits (``placement="inside"``, I-JEPA
style) centre patches are targeted several times more often than border patches. The default
``"uniform"`` draws the corner from ``[-(s-1), g-1]`` and clips the block to the grid, so every
patch is covered by exactly ``s`` of the ``g + s - 1`` placements.

Each sample's context and target lists are cut to the batch minimum by a *random* subset
(cutting the sorted list would drop the bottom-right patches).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch

from leapbot_lite.config import check


@dataclass
class BlockSpec:
    """One mask generator: ``n_blocks`` rectangles of ``scale`` (fraction of the h*w grid)."""

    n_blocks: int = 4
    scale: tuple[float, float] = (0.15, 0.15)
    aspect: tuple[float, float] = (0.75, 1.5)

    def __post_init__(self):
        self.scale, self.aspect = tuple(self.scale), tuple(self.aspect)
        check(self.n_blocks >= 1, "n_blocks", ">= 1", self.n_blocks)
        check(0 < self.scale[0] <= self.scale[1] <= 1, "scale", "0 < lo <= hi <= 1", self.scale)
        check(0 < self.aspect[0] <= self.aspect[1], "aspect", "0 < lo <= hi", self.aspect)


@dataclass
class MaskConfig:
    """Mask generators (each takes an equal share of the batch) and placement rule."""

    specs: tuple[BlockSpec, ...] = field(
        default_factory=lambda: (BlockSpec(8, (0.15, 0.15)), BlockSpec(2, (0.7, 0.7)))
    )
    placement: str = "uniform"  # "uniform" (unbiased coverage) | "inside" (biased, for tests)
    min_context: int = 4  # spatial context patches per sample, at least
    max_tries: int = 50

    def __post_init__(self):
        self.specs = tuple(BlockSpec(**s) if isinstance(s, dict) else s for s in self.specs)
        check(len(self.specs) >= 1, "specs", "at least one BlockSpec", self.specs)
        check(self.placement in ("uniform", "inside"), "placement", "'uniform' or 'inside'",
              self.placement)
        check(self.min_context >= 1, "min_context", ">= 1", self.min_context)

    @classmethod
    def preset(cls, scale: str) -> "MaskConfig":
        # V-JEPA: short-range 8 blocks of 0.15 + long-range 2 blocks of 0.7; toy/small use 0.4
        # for the long range (an 8x8 grid would keep too few context patches).
        if scale == "paper":
            return cls()
        return cls(specs=(BlockSpec(8, (0.15, 0.15)), BlockSpec(2, (0.4, 0.4))))


def sample_block(rng: np.random.Generator, g_h: int, g_w: int, spec: BlockSpec,
                 placement: str) -> tuple[int, int, int, int]:
    """One rectangle ``(top, left, height, width)``, already clipped to the grid."""
    s = rng.uniform(*spec.scale) * g_h * g_w
    r = math.exp(rng.uniform(math.log(spec.aspect[0]), math.log(spec.aspect[1])))
    h = int(min(g_h, max(1, round(math.sqrt(s * r)))))
    w = int(min(g_w, max(1, round(math.sqrt(s / r)))))
    if placement == "inside":
        top, left = int(rng.integers(0, g_h - h + 1)), int(rng.integers(0, g_w - w + 1))
    else:  # uniform coverage: corner from [-(h-1), g-1], block clipped to the grid
        top, left = int(rng.integers(-(h - 1), g_h)), int(rng.integers(-(w - 1), g_w))
    t0, l0 = max(top, 0), max(left, 0)
    return t0, l0, min(top + h, g_h) - t0, min(left + w, g_w) - l0


def sample_spatial_mask(rng: np.random.Generator, g_h: int, g_w: int, spec: BlockSpec,
                        cfg: MaskConfig) -> np.ndarray:
    """Boolean target mask ``(h, w)``: the union of the spec's blocks (context = ~mask)."""
    for _ in range(cfg.max_tries):
        m = np.zeros((g_h, g_w), dtype=bool)
        for _ in range(spec.n_blocks):
            t, l, h, w = sample_block(rng, g_h, g_w, spec, cfg.placement)
            m[t:t + h, l:l + w] = True
        if (~m).sum() >= cfg.min_context and m.any():
            return m
    # Extremely rare with sane specs: fall back to the last draw, freeing random patches.
    free = rng.permutation(np.flatnonzero(m))[: cfg.min_context]
    m.flat[free] = False
    return m


@dataclass
class Masks:
    """Index lists for one mask generator: ``ctx (b, n_c)`` and ``tgt (b, n_t)``, disjoint."""

    ctx: torch.Tensor
    tgt: torch.Tensor


def sample_masks(rng: np.random.Generator, batch: int, grid: tuple[int, int, int],
                 spec: BlockSpec, cfg: MaskConfig) -> Masks:
    """Context/target token indices (frame-major over ``grid = (t', h, w)``) for a batch."""
    t, g_h, g_w = grid
    offs = (np.arange(t) * g_h * g_w)[:, None]  # tube masking: the same pattern at every step
    ctx_lists, tgt_lists = [], []
    for _ in range(batch):
        m = sample_spatial_mask(rng, g_h, g_w, spec, cfg).reshape(-1)
        tgt_lists.append((offs + np.flatnonzero(m)[None]).reshape(-1))
        ctx_lists.append((offs + np.flatnonzero(~m)[None]).reshape(-1))

    def cut(lists):  # random subset of the shortest length, then sorted (unbiased truncation)
        k = min(len(x) for x in lists)
        return torch.as_tensor(np.stack([np.sort(rng.permutation(x)[:k]) for x in lists]),
                               dtype=torch.long)

    return Masks(ctx=cut(ctx_lists), tgt=cut(tgt_lists))


def sample_mask_set(rng: np.random.Generator, batch: int, grid: tuple[int, int, int],
                    cfg: MaskConfig) -> list[tuple[slice, Masks]]:
    """Split a batch among the generators: ``[(batch slice, Masks), ...]`` (V-JEPA style)."""
    n = len(cfg.specs)
    check(batch >= n, "batch_size", f">= number of mask specs ({n})", batch)
    bounds = np.linspace(0, batch, n + 1).round().astype(int)
    return [(slice(int(a), int(b)), sample_masks(rng, int(b - a), grid, spec, cfg))
            for a, b, spec in zip(bounds[:-1], bounds[1:], cfg.specs)]


def coverage(cfg: MaskConfig, grid: tuple[int, int, int], draws: int, seed: int = 0,
             spec_index: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Fraction of draws in which each spatial patch is a target / a context token: (h, w) each."""
    rng = np.random.default_rng(seed)
    _, g_h, g_w = grid
    tgt = np.zeros((g_h, g_w))
    spec = cfg.specs[spec_index]
    for _ in range(draws):  # one sample per draw: no batch truncation, target = spatial mask
        tgt += sample_spatial_mask(rng, g_h, g_w, spec, cfg)
    tgt /= draws
    return tgt, 1.0 - tgt
