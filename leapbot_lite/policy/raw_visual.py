"""Raw camera frames as context tokens: the paper's ablation (a) baseline "without semantic
context", which keeps raw visual input and proprioception (Sec. "Ablation Studies").

With ``PolicyConfig.raw_visual = s > 0`` both camera frames are downsampled to ``s x s`` px and
cut into 8 x 8 patches, each embedded linearly, plus a learned position-and-view embedding:

    pixels (b, v, s, s, 3) uint8 -> x = pixels / 255 - 1/2
    tokens (b, v * (s/8)^2, text_dim) = Conv_8x8/8(x) + e_pos

The tokens join the instruction tokens in the action stream's context.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn

from leapbot_lite.config import check

PATCH = 8  # pixels per patch side


def downsample(frames, size: int) -> np.ndarray:
    """``(..., H, W, 3)`` uint8 -> ``(..., size, size, 3)`` uint8 by area averaging."""
    x = np.asarray(frames)
    h, w = x.shape[-3:-1]
    check(h % size == 0 and w % size == 0, "frames", f"H, W multiples of {size}", (h, w))
    if (h, w) == (size, size):
        return x
    fh, fw = h // size, w // size
    y = x.reshape(*x.shape[:-3], size, fh, size, fw, 3).astype(np.float32).mean((-4, -2))
    return np.rint(y).astype(np.uint8)


def observation_pixels(obs: dict, size: int, views=("third", "wrist")) -> torch.Tensor:
    """One observation's camera frames -> ``(v, size, size, 3)`` uint8."""
    return torch.as_tensor(np.stack([downsample(obs[v], size) for v in views]))


def pixel_table(demos_dir, frame_episode: torch.Tensor, frame_step: torch.Tensor, size: int,
                views=("third", "wrist")) -> torch.Tensor:
    """``(F, v, size, size, 3)`` uint8: the demo frames at ``frame_episode (F,)``,
    ``frame_step (F,)``."""
    from leapbot_lite.data.episodes import episode_filename, read_episode

    out = torch.zeros(len(frame_episode), len(views), size, size, 3, dtype=torch.uint8)
    for e in torch.unique(frame_episode).tolist():
        rows = torch.nonzero(frame_episode == e).flatten()
        ep = read_episode(Path(demos_dir) / episode_filename(e), keys=tuple(views))
        s = frame_step[rows].numpy()
        for k, v in enumerate(views):
            out[rows, k] = torch.as_tensor(downsample(np.asarray(ep[v])[s], size))
    return out


class RawVisualEmbed(nn.Module):
    """``pixels (b, v, s, s, 3)`` uint8 -> context tokens ``(b, v * (s / 8)^2, dim)``."""

    def __init__(self, size: int, dim: int, n_views: int = 2):
        super().__init__()
        check(size > 0 and size % PATCH == 0, "raw_visual", f"a multiple of {PATCH}", size)
        self.size, self.n_views = size, n_views
        self.patch = nn.Conv2d(3, dim, kernel_size=PATCH, stride=PATCH)
        n = n_views * (size // PATCH) ** 2
        self.pos = nn.Parameter(torch.randn(1, n, dim) * 0.02)

    def forward(self, pixels: torch.Tensor) -> torch.Tensor:
        b, v, s = pixels.shape[:3]
        check(tuple(pixels.shape[1:]) == (self.n_views, self.size, self.size, 3), "pixels",
              f"(b, {self.n_views}, {self.size}, {self.size}, 3)", tuple(pixels.shape))
        x = pixels.float().div(255.0).sub(0.5).reshape(b * v, s, s, 3).permute(0, 3, 1, 2)
        tok = self.patch(x).flatten(2).transpose(1, 2)  # (b v, (s/8)^2, dim)
        return tok.reshape(b, -1, tok.shape[-1]) + self.pos
