"""Rotary position embeddings: 3D RoPE over (t, h, w) for semantic tokens, 1D RoPE for actions.

Appendix "Modality-Specific Positional Encoding": ``(Q_s, K_s) <- RoPE_3D(Q_s, K_s)`` and
``(Q_a, K_a) <- RoPE_1D(Q_a, K_a)``. Pair ``i`` (channels ``2i, 2i + 1``) of position ``p`` turns
by ``p * theta ** (-i / n_pairs)``. 3D split (Wan2.1): h and w get ``2 * (d // 6)`` channels
each, time the rest, each axis its own frequency ladder. A semantic token of view ``v``, frame
``tau``, row ``y``, column ``x`` sits at ``(tau, y, x + v * w)``; future frames continue the
time axis; action token ``k`` sits at ``k``.
"""

from __future__ import annotations

import torch

from leapbot_lite.config import check

DEFAULT_THETA = 10000.0


def axis_split(head_dim: int) -> tuple[int, int, int]:
    """Channels of the (t, h, w) axes for a head of width ``head_dim`` (Wan2.1 split)."""
    check(head_dim % 2 == 0 and head_dim >= 6, "head_dim", "an even int >= 6 (3D RoPE)", head_dim)
    hw = 2 * (head_dim // 6)
    return head_dim - 2 * hw, hw, hw


def _angles_1d(pos: torch.Tensor, channels: int, theta: float) -> torch.Tensor:
    """pos (n,) -> angles (n, channels // 2) in float64."""
    n_pairs = channels // 2
    freq = theta ** (-torch.arange(n_pairs, dtype=torch.float64) / max(n_pairs, 1))
    return pos.to(torch.float64)[:, None] * freq[None]


def rope_1d_angles(pos: torch.Tensor, head_dim: int, theta: float = DEFAULT_THETA) -> torch.Tensor:
    """1D RoPE angles for integer positions ``pos`` (n,) -> (n, head_dim // 2) float32."""
    check(head_dim % 2 == 0, "head_dim", "an even int", head_dim)
    check(pos.ndim == 1, "pos", "a 1-D tensor of positions", tuple(pos.shape))
    return _angles_1d(pos, head_dim, theta).float()


def rope_3d_angles(pos: torch.Tensor, head_dim: int, theta: float = DEFAULT_THETA) -> torch.Tensor:
    """3D RoPE angles for positions ``pos`` (n, 3) = (t, h, w) -> (n, head_dim // 2) float32."""
    check(pos.ndim == 2 and pos.shape[1] == 3, "pos", "a (n, 3) tensor of (t, h, w)",
          tuple(pos.shape))
    parts = [_angles_1d(pos[:, i], c, theta) for i, c in enumerate(axis_split(head_dim))]
    return torch.cat(parts, dim=1).float()


def rope_tables(angles: torch.Tensor) -> torch.Tensor:
    """Precomputed rotation table: angles (n, d / 2) -> (2, n, d / 2) = stack(cos, sin)."""
    return torch.stack([angles.cos(), angles.sin()])


def apply_rope(x: torch.Tensor, table: torch.Tensor) -> torch.Tensor:
    """Rotate pair ``(x[2i], x[2i + 1])`` of ``x`` (..., n, d) by angle ``i`` of ``table``
    (2, n, d / 2) from ``rope_tables``."""
    if not (table.ndim == 3 and table.shape[0] == 2 and x.shape[-1] == 2 * table.shape[-1]
            and x.shape[-2] == table.shape[1]):  # the message is built only on failure
        check(False, "rope table",
              f"shape (2, {x.shape[-2]}, {x.shape[-1] // 2}) for x of shape {tuple(x.shape)}",
              tuple(table.shape))
    cos, sin = table[0].to(x.dtype), table[1].to(x.dtype)
    x1, x2 = x[..., 0::2], x[..., 1::2]
    out = torch.stack([x1 * cos - x2 * sin, x1 * sin + x2 * cos], dim=-1)
    return out.flatten(-2)


def semantic_positions(n_views: int, t: int, h: int, w: int, t_offset: int = 0) -> torch.Tensor:
    """(t, h, w) positions (n, 3) of tokens in (view, frame, row, column) order; views side by
    side along w, frames from ``t_offset``."""
    v, tt, yy, xx = torch.meshgrid(torch.arange(n_views), torch.arange(t), torch.arange(h),
                                   torch.arange(w), indexing="ij")
    pos = torch.stack([tt + t_offset, yy, xx + v * w], dim=-1)
    return pos.reshape(-1, 3)
