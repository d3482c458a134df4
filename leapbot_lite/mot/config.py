"""``MoTConfig``: sizes of the asymmetric Mixture-of-Transformers at the three scales.

Each of ``n_views`` views gives ``t * (h / ph) * (w / pw)`` anchor tokens and as many future
tokens (``grid = (t, h, w)``, the ISAE latent grid; ``patch = (ph, pw)`` latents merged per
token), the chunk ``horizon`` action tokens, the context ``text_len`` + 1 (proprio) tokens.

Paper preset: the appendix gives both DiTs 30 blocks, hidden 1664 and 24 heads, but 1664 / 24
is not a head width; we keep all three and choose ``head_dim = 64``, so attention runs in an
inner width of 24 x 64 = 1536 (Q/K/V ``1664 -> 1536``, output ``1536 -> 1664``).
"""

from __future__ import annotations

from dataclasses import dataclass

from leapbot_lite.config import check
from leapbot_lite.mot.masks import MASK_VARIANTS


# The presets, per scale.
# toy: 2 views x 2x2 tokens (8x8 latents merged 4x4) -> 8 anchor + 8 future + 8 actions.
# small: 2 views x 8x8 latents merged 2x2 -> 32 anchor + 32 future + 16 actions.
# paper: the appendix tables (30 blocks, hidden 1664, 24 heads, ISAE latent 96, shift 5.0,
# 24 x 24 V-JEPA tokens per frame). Not in the paper: views = 2, horizon 16, MLP ratio 4, text
# width 4096 (T5-XXL's d_model), 512 tokens.
PRESETS = {
    "toy": dict(d_model=32, depth=2, heads=2, d_z=8, grid=(1, 8, 8), patch=(4, 4), horizon=8,
                text_dim=32, text_len=8),
    "small": dict(d_model=128, depth=4, heads=4, d_z=32, grid=(1, 8, 8), patch=(2, 2),
                  horizon=16, text_dim=64, text_len=16),
    "paper": dict(d_model=1664, depth=30, heads=24, head_dim=64, d_z=96, grid=(1, 24, 24),
                  patch=(1, 1), horizon=16, text_dim=4096, text_len=512, mask_variant="paper",
                  shift=5.0, euler_steps=10),
}


@dataclass
class MoTConfig:
    """Asymmetric MoT (Anchor DiT + Action DiT) sizes; both streams share width/depth/heads."""

    d_model: int = 128
    depth: int = 4
    heads: int = 4
    head_dim: int | None = None      # None: d_model // heads (must divide)
    mlp_ratio: float = 4.0
    d_z: int = 16                    # ISAE latent width
    n_views: int = 2
    grid: tuple[int, int, int] = (1, 8, 8)   # ISAE latent grid (t, h, w) per view
    patch: tuple[int, int] = (1, 1)  # latents merged per semantic token (ph, pw)
    horizon: int = 16                # action chunk length H
    action_dim: int = 7
    proprio_dim: int = 7
    text_dim: int = 64
    text_len: int = 16               # text tokens of the offline encoder
    mask_variant: str = "paper"      # "paper" | "parity" (see masks.py)
    shift: float = 5.0               # timestep shift s (flow.py), both schedulers
    euler_steps: int = 10
    rope_theta: float = 10000.0

    def __post_init__(self) -> None:
        self.grid = tuple(self.grid)
        self.patch = tuple(self.patch)
        for name in ("d_model", "depth", "heads", "d_z", "n_views", "horizon", "action_dim",
                     "proprio_dim", "text_dim", "text_len", "euler_steps"):
            value = getattr(self, name)
            check(isinstance(value, int) and value >= 1, name, "a positive int", value)
        if self.head_dim is None:
            check(self.d_model % self.heads == 0, "heads",
                  f"a divisor of d_model={self.d_model} (or set head_dim explicitly)", self.heads)
        check(self.dim_head % 2 == 0 and self.dim_head >= 6, "head_dim",
              "an even int >= 6 (3D RoPE needs pairs on each axis)", self.dim_head)
        check(len(self.grid) == 3 and all(isinstance(g, int) and g >= 1 for g in self.grid),
              "grid", "three positive ints (t, h, w)", self.grid)
        check(len(self.patch) == 2 and all(isinstance(p, int) and p >= 1 for p in self.patch),
              "patch", "two positive ints (ph, pw)", self.patch)
        check(self.grid[1] % self.patch[0] == 0 and self.grid[2] % self.patch[1] == 0, "patch",
              f"divisors of the grid's (h, w) = {self.grid[1:]}", self.patch)
        check(self.mlp_ratio > 0, "mlp_ratio", "> 0", self.mlp_ratio)
        check(self.mask_variant in MASK_VARIANTS, "mask_variant", f"one of {tuple(MASK_VARIANTS)}",
              self.mask_variant)
        check(self.shift > 0, "shift", "> 0", self.shift)

    @property
    def dim_head(self) -> int:
        return self.head_dim if self.head_dim is not None else self.d_model // self.heads

    @property
    def inner_dim(self) -> int:
        """Attention width ``heads * head_dim`` (differs from d_model only in the paper preset)."""
        return self.heads * self.dim_head

    @property
    def token_grid(self) -> tuple[int, int, int]:
        """(t, h', w') semantic tokens per view after patch merging."""
        t, h, w = self.grid
        return t, h // self.patch[0], w // self.patch[1]

    @property
    def n_anchor(self) -> int:
        """Anchor (current-observation) semantic tokens per sample."""
        t, h, w = self.token_grid
        return self.n_views * t * h * w

    @property
    def n_future(self) -> int:
        return self.n_anchor

    @property
    def token_dim(self) -> int:
        """Width of one semantic token's raw input: ``ph * pw * d_z``."""
        return self.patch[0] * self.patch[1] * self.d_z

    @property
    def n_context(self) -> int:
        return self.text_len + 1

    @classmethod
    def preset(cls, scale: str) -> MoTConfig:
        check(scale in PRESETS, "scale", f"one of {tuple(PRESETS)}", scale)
        return cls(**PRESETS[scale])
