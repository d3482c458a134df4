"""A small V-JEPA-style video ViT: tubelet patch embedding, encoder and masked predictor.

The encoder sees clips ``(b, t, 3, H, W)`` (frames first, channels second, as transformers'
``VJEPA2Model``), cuts them into tubelets of ``tubelet`` frames x ``patch x patch`` pixels,
adds fixed 3-D sin-cos positions and runs pre-norm transformer blocks. Tokens are flattened
frame-major ``(t', h, w)``, so token ``i`` has time ``i // (h*w)`` and spatial index ``i % (h*w)``.

``Encoder.forward(x, keep=idx)`` keeps only the ``keep`` tokens before the blocks (V-JEPA's
``apply_masks`` after ``patch_embed``). The predictor is a narrow transformer over
``[context tokens ; mask tokens]`` (a learned mask token plus the target positions per target).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from leapbot_lite.config import check


# The presets, per scale. paper: appendix "Model Architecture": 384x384 frames, 576 tokens per
# frame (24x24 at patch 16), d = 1664. The rest is V-JEPA 2.1's ViT-G/16
# (`vit_gigantic_xformers`: 48 blocks, 26 heads of 64, MLP ratio 64/13); tubelet 2 as V-JEPA 2.
# The predictor width/depth are V-JEPA 2's defaults (384, 12 layers, 12 heads), not stated in the
# paper.
PRESETS = {
    "toy": dict(dim=64, depth=2, heads=4, pred_dim=32, pred_depth=1, pred_heads=4),
    "small": dict(dim=128, depth=4, heads=4, pred_dim=64, pred_depth=2, pred_heads=4),
    "paper": dict(image_size=384, patch_size=16, frames_per_clip=2, tubelet=2, dim=1664,
                  depth=48, heads=26, mlp_ratio=64 / 13, pred_dim=384, pred_depth=12,
                  pred_heads=12),
}


@dataclass
class JEPAConfig:
    """Architecture of the JEPA encoder and predictor (paper preset: V-JEPA 2.1 ViT-G/16)."""

    image_size: int = 64
    patch_size: int = 8
    frames_per_clip: int = 2  # t: frames per training clip
    tubelet: int = 2  # frames per token (1 = single-frame tokens)
    in_chans: int = 3
    dim: int = 128  # d
    depth: int = 4
    heads: int = 4
    mlp_ratio: float = 4.0
    pred_dim: int = 64
    pred_depth: int = 2
    pred_heads: int = 4
    qkv_bias: bool = True

    def __post_init__(self):
        check(self.image_size > 0 and self.patch_size > 0 and self.image_size % self.patch_size == 0,
              "image_size", f"a positive multiple of patch_size={self.patch_size}", self.image_size)
        check(self.tubelet in (1, 2), "tubelet", "1 or 2", self.tubelet)
        check(self.frames_per_clip >= 1 and self.frames_per_clip % self.tubelet == 0,
              "frames_per_clip", f"a positive multiple of tubelet={self.tubelet}", self.frames_per_clip)
        check(self.dim % self.heads == 0, "dim", f"divisible by heads={self.heads}", self.dim)
        check(self.dim % 2 == 0, "dim", "even (sin-cos positions)", self.dim)
        check(self.pred_dim % self.pred_heads == 0, "pred_dim",
              f"divisible by pred_heads={self.pred_heads}", self.pred_dim)
        check(self.pred_dim % 2 == 0, "pred_dim", "even (sin-cos positions)", self.pred_dim)
        check(self.depth >= 1 and self.pred_depth >= 1, "depth", ">= 1", (self.depth, self.pred_depth))

    @property
    def grid(self) -> tuple[int, int, int]:
        """Token grid ``(t', h, w)`` of one training clip."""
        g = self.image_size // self.patch_size
        return (self.frames_per_clip // self.tubelet, g, g)

    @classmethod
    def preset(cls, scale: str) -> "JEPAConfig":
        check(scale in PRESETS, "scale", f"one of {tuple(PRESETS)}", scale)
        return cls(**PRESETS[scale])


def sincos_1d(pos: torch.Tensor, dim: int) -> torch.Tensor:
    """Sin-cos embedding of positions ``pos`` (n,) -> (n, dim); ``dim`` even."""
    omega = 1.0 / 10000 ** (torch.arange(dim // 2, dtype=torch.float64) / max(dim // 2, 1))
    out = pos.double()[:, None] * omega[None]
    return torch.cat([out.sin(), out.cos()], dim=1).float()


def sincos_3d(grid: tuple[int, int, int], dim: int) -> torch.Tensor:
    """Fixed 3-D sin-cos positions for a ``(t', h, w)`` grid -> (t'*h*w, dim), frame-major.

    The width is split as V-JEPA does: about a quarter for time, the rest shared by h and w.
    """
    t, h, w = grid
    d_s = 2 * ((3 * dim // 8) // 2)  # even share for each spatial axis
    d_t = dim - 2 * d_s
    tt, hh, ww = torch.meshgrid(torch.arange(t), torch.arange(h), torch.arange(w), indexing="ij")
    parts = [sincos_1d(hh.flatten(), d_s), sincos_1d(ww.flatten(), d_s)]
    if d_t > 0:
        parts.insert(0, sincos_1d(tt.flatten(), d_t))
    return torch.cat(parts, dim=1)


class Attention(nn.Module):
    """Multi-head self-attention; ``qkv`` and ``proj`` are the LoRA targets."""

    def __init__(self, dim: int, heads: int, qkv_bias: bool = True):
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(dim, 3 * dim, bias=qkv_bias)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x (b, n, d) -> (b, n, d)."""
        b, n, d = x.shape
        qkv = self.qkv(x).view(b, n, 3, self.heads, d // self.heads).permute(2, 0, 3, 1, 4)
        out = F.scaled_dot_product_attention(qkv[0], qkv[1], qkv[2])  # (b, heads, n, d_h)
        return self.proj(out.transpose(1, 2).reshape(b, n, d))


class Block(nn.Module):
    """Pre-norm transformer block: ``x + attn(ln(x))``, ``x + mlp(ln(x))``."""

    def __init__(self, dim: int, heads: int, mlp_ratio: float, qkv_bias: bool = True):
        super().__init__()
        hidden = int(round(dim * mlp_ratio))
        self.norm1 = nn.LayerNorm(dim, eps=1e-6)
        self.attn = Attention(dim, heads, qkv_bias)
        self.norm2 = nn.LayerNorm(dim, eps=1e-6)
        self.mlp = nn.Sequential(nn.Linear(dim, hidden), nn.GELU(), nn.Linear(hidden, dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.attn(self.norm1(x))
        return x + self.mlp(self.norm2(x))


def _blocks(dim: int, heads: int, depth: int, cfg: JEPAConfig) -> nn.Sequential:
    """``depth`` :class:`Block` s of width ``dim`` (state-dict names ``blocks.<i>.*``)."""
    return nn.Sequential(*(Block(dim, heads, cfg.mlp_ratio, cfg.qkv_bias) for _ in range(depth)))


def _init_weights(module: nn.Module) -> None:
    if isinstance(module, nn.Linear):
        nn.init.trunc_normal_(module.weight, std=0.02)
        if module.bias is not None:
            nn.init.zeros_(module.bias)
    elif isinstance(module, nn.LayerNorm):
        nn.init.ones_(module.weight)
        nn.init.zeros_(module.bias)


def cached_positions(cache: dict, grid: tuple[int, int, int], dim: int, device) -> torch.Tensor:
    """(n, dim) sin-cos positions of a grid, cached in ``cache`` per grid and device."""
    key = (tuple(grid), str(device))
    if key not in cache:
        cache[key] = sincos_3d(grid, dim).to(device)
    return cache[key]


def gather_tokens(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """x (b, n, d), idx (b, k) long -> (b, k, d): V-JEPA's ``apply_masks`` for one mask."""
    return torch.gather(x, 1, idx[..., None].expand(-1, -1, x.shape[-1]))


class Encoder(nn.Module):
    """Video ViT: (b, t, 3, H, W) float -> (b, n, d) tokens after a final LayerNorm."""

    def __init__(self, cfg: JEPAConfig):
        super().__init__()
        self.cfg = cfg
        p, k = cfg.patch_size, cfg.tubelet
        self.patch_embed = nn.Conv3d(cfg.in_chans, cfg.dim, kernel_size=(k, p, p), stride=(k, p, p))
        self.blocks = _blocks(cfg.dim, cfg.heads, cfg.depth, cfg)
        self.norm = nn.LayerNorm(cfg.dim, eps=1e-6)
        self.apply(_init_weights)
        self._pos: dict[tuple[int, int, int], torch.Tensor] = {}

    def grid_for(self, t: int, h: int, w: int) -> tuple[int, int, int]:
        p, k = self.cfg.patch_size, self.cfg.tubelet
        return (t // k, h // p, w // p)

    def forward(self, x: torch.Tensor, keep: torch.Tensor | None = None) -> torch.Tensor:
        """x (b, t, c, H, W); keep (b, n_c) token indices or None -> (b, n_c or n, d)."""
        z = self.patch_embed(x.transpose(1, 2))  # (b, d, t', h, w)
        pos = cached_positions(self._pos, tuple(z.shape[2:]), self.cfg.dim, z.device)
        z = z.flatten(2).transpose(1, 2) + pos.to(z.dtype)  # (b, n, d), frame-major
        if keep is not None:
            z = gather_tokens(z, keep)  # only context tokens enter the blocks
        return self.norm(self.blocks(z))


class Predictor(nn.Module):
    """Narrow transformer: context features + mask tokens at target positions -> targets."""

    def __init__(self, cfg: JEPAConfig):
        super().__init__()
        self.cfg = cfg
        self.embed = nn.Linear(cfg.dim, cfg.pred_dim)
        self.mask_token = nn.Parameter(torch.zeros(1, 1, cfg.pred_dim))
        self.blocks = _blocks(cfg.pred_dim, cfg.pred_heads, cfg.pred_depth, cfg)
        self.norm = nn.LayerNorm(cfg.pred_dim, eps=1e-6)
        self.head = nn.Linear(cfg.pred_dim, cfg.dim)
        self.apply(_init_weights)
        nn.init.trunc_normal_(self.mask_token, std=0.02)
        self._pos: dict = {}

    def forward(self, ctx: torch.Tensor, ctx_idx: torch.Tensor, tgt_idx: torch.Tensor,
                grid: tuple[int, int, int]) -> torch.Tensor:
        """ctx (b, n_c, d) features at ctx_idx (b, n_c); tgt_idx (b, n_t) -> (b, n_t, d)."""
        pos = cached_positions(self._pos, grid, self.cfg.pred_dim, ctx.device)
        pos = pos.to(ctx.dtype)[None].expand(ctx.shape[0], -1, -1)  # (b, n, pd)
        x = self.embed(ctx) + gather_tokens(pos, ctx_idx)
        m = self.mask_token.to(ctx.dtype) + gather_tokens(pos, tgt_idx)  # (b, n_t, pd)
        z = self.blocks(torch.cat([x, m], dim=1))
        return self.head(self.norm(z[:, ctx.shape[1]:]))


def count_params(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())
