"""``MoTConfig``: sizes of the asymmetric Mixture-of-Transformers at the three scales.

Token counts (one sample): each of ``n_views`` views contributes ``t * (h / ph) * (w / pw)``
anchor tokens (current observation) and as many future tokens, where ``grid = (t, h, w)`` is
the ISAE latent grid and ``patch = (ph, pw)`` merges ``ph x pw`` neighbouring latents into one
token (concatenated, then ``Proj``); the action chunk gives ``horizon`` tokens; the context is
``text_len`` text tokens plus one proprioception token.

**Paper preset and the 1664 / 24 inconsistency.** The appendix (Table "Architecture
hyperparameters") gives both DiTs 30 blocks, hidden 1664 and 24 heads, but 1664 / 24 = 69.33
is not a head width. We keep all three numbers and choose ``head_dim = 64`` (V-JEPA 2.1's and
Wan's head width family; even, and 3D RoPE splits it 24/20/20), so attention runs in an inner
width of 24 x 64 = 1536 with the Q/K/V projections ``1664 -> 1536`` and the output projection
``1536 -> 1664``. (The alternative, 26 heads of 64 = 1664, changes the paper's head count.)
Values the paper does not state are marked "not in the paper" below.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from leapbot_lite.config import ConfigError, added_field, check
from leapbot_lite.mot.masks import MASK_VARIANTS

ACTION_ROPES = ("full", "time")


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
    # Not in the paper (off by default): fixed sin-cos (t, h', w') positions added to every
    # semantic token's embedding, as DiT does, on top of the paper's 3D RoPE (RoPE rotates only
    # queries and keys, so the values an action token reads carry no position). Measured at
    # small scale, 200 demos: held-out action MSE 0.0099 with vs 0.0103 without, closed loop
    # 0/20 both. 1000 demos, delta actions, 3000 steps (`--set abs_pos=true`): held-out joint
    # MSE 0.0217 with vs 0.0057 without, closed loop 0/50 vs 1/50.
    abs_pos: bool = False
    # Not in the paper (off by default): a learnt per-place embedding e_pos (n_anchor / V places
    # per view, std 0.02 at init, as e_view) added to every semantic token, so the values an
    # action token reads say where they came from (DiT-style learnt positions). Measured with
    # action_rope="time" (small, 1000 demos, 3000 steps): held-out joint MSE 0.0062 vs 0.0057,
    # closed loop 0/50 vs 1/50, observation swap 0.022 vs 0.023 rad: no better.
    learnt_pos: bool = added_field(False)
    # Init std of e_pos (not in the paper). At 0.02 (as e_view) a place is ~0.2 in norm against
    # ~6.5 for a token's content, so the values an action token reads barely say where they
    # came from; at 1.0 they do. It does not help: mot.binding_check (one object code,
    # regression, 1500 steps, seeds 0 / 1 / 2) ends at held-out error 0.84 / 0.73 / 0.29 with
    # learnt_pos and pos_std=1.0 against 0.39 / 0.19 / 0.018 without e_pos; the policy with
    # learnt_pos, pos_std=1.0: closed loop 0/50, held-out joint MSE 0.0063 (README).
    pos_std: float = added_field(0.02)
    # Initial value of every residual gate (the gate rows of each AdaLN Linear's bias; its weight
    # stays zero). 0.0 is AdaLN-Zero (DiT; the paper's blocks): each block starts as the
    # identity. Not in the paper: 1.0 starts the blocks as plain pre-LN residual layers. The
    # synthetic check (mot.binding_check, one object code, regression, 1500 steps, seeds 0 / 1 /
    # 2) ends at held-out error 0.031 / 0.090 / 0.164 with gate_init=1.0 against 0.39 / 0.19 /
    # 0.018 with 0.0: it leaves the plateau earlier in two seeds of three. The policy with 1.0:
    # closed loop 2/50, held-out joint MSE 0.0058, observation swap 0.012 rad (README).
    gate_init: float = added_field(0.0)
    # How action token k is rotated. The paper says only "RoPE_1D" for actions. "full": the 1D
    # ladder over the whole head (each pair i at k * theta^(-i / n_pairs)); "time": action k sits
    # at 3D position (k, 0, 0) of the semantic table (M-RoPE style), so an action query and a
    # semantic key (tau, y, x) meet at a true relative offset (k - tau, -y, -x).
    action_rope: str = added_field("full")
    # Not in the paper (off by default): the instruction also enters every block's AdaLN, as
    # DiT's class label does (c = e_t + e_y): an MLP of the masked mean of the raw text tokens
    # is added to both streams' timestep conditions. The modulation is then a FiLM of each
    # token by the instruction, so a semantic token can tell "I am the named object" within one
    # block; with cross-attention alone that takes two hops (action -> text, then -> scene).
    # Measured, no gain: mot.binding_check (4 codes, one named, regression, 3000 steps) 0.835
    # (mean 0.838); evaluation.mot_binding (the policy's latents) held-out 0.160 m vs 0.170 m
    # (mean 0.167); the policy (uniform layout, 3000 steps) 0/50, held-out joint MSE 0.0061.
    text_adaln: bool = added_field(False)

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
        check(isinstance(self.abs_pos, bool), "abs_pos", "a bool", self.abs_pos)
        check(isinstance(self.learnt_pos, bool), "learnt_pos", "a bool", self.learnt_pos)
        check(isinstance(self.pos_std, (int, float)) and self.pos_std > 0, "pos_std",
              "a number > 0", self.pos_std)
        check(isinstance(self.gate_init, (int, float)) and math.isfinite(self.gate_init),
              "gate_init", "a finite number", self.gate_init)
        check(isinstance(self.text_adaln, bool), "text_adaln", "a bool", self.text_adaln)
        check(self.action_rope in ACTION_ROPES, "action_rope", f"one of {ACTION_ROPES}",
              self.action_rope)

    # Derived sizes -------------------------------------------------------------------------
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
        if scale == "toy":
            # 2 views x 2x2 tokens (8x8 latents merged 4x4) -> 8 anchor + 8 future + 8 actions.
            return cls(d_model=32, depth=2, heads=2, d_z=8, grid=(1, 8, 8), patch=(4, 4),
                       horizon=8, text_dim=32, text_len=8)
        if scale == "small":
            # 2 views x 8x8 latents merged 2x2 -> 32 anchor + 32 future + 16 actions: cached
            # inference costs (32 + 10 * 16) / (10 * 80) = 0.24 of joint denoising in token
            # counts. (Unmerged, 272 tokens made a training step 3.5x slower on 2 CPU cores.)
            return cls(d_model=128, depth=4, heads=4, d_z=32, grid=(1, 8, 8), patch=(2, 2),
                       horizon=16, text_dim=64, text_len=16)
        if scale == "paper":
            # Appendix tables: 30 blocks, hidden 1664, 24 heads (head_dim 64, see module doc),
            # ISAE latent 96, shift 5.0; 576 V-JEPA tokens per frame = 24 x 24, a 2-frame
            # clip is one tubelet (t' = 1). Not in the paper: views = 2 (LIBERO's agent-view +
            # wrist), horizon 16, MLP ratio 4, text width 4096 (T5-XXL's d_model), 512 tokens.
            return cls(d_model=1664, depth=30, heads=24, head_dim=64, d_z=96, grid=(1, 24, 24),
                       patch=(1, 1), horizon=16, text_dim=4096, text_len=512,
                       mask_variant="paper", shift=5.0, euler_steps=10)
        raise ConfigError(f"scale: expected one of ('toy', 'small', 'paper'), got {scale!r}")
