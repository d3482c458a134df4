"""Transformer blocks of the asymmetric MoT: per-stream weights, one joint masked attention.

Appendix "Detailed Formulation of Asymmetric MoT Denoising". Each block holds two
``StreamLayer``s, ``s`` (Anchor DiT) and ``a`` (Action DiT), with separate weights:

1. AdaLN (eq. AdaLN(X, t) = gamma(t) * LN(X) + beta(t)) per stream (anchor tokens use t = 0).
2. Per-stream Q, K, V; 3D RoPE on (Q_s, K_s), 1D RoPE on (Q_a, K_a).
3. Joint attention over [H_s; H_a] with the asymmetric mask M (eq. Attn_asym), gated residual.
4. Per-stream cross-attention to the shared context C (eq. CrossAttn), plain residual.
5. Per-stream AdaLN-modulated FFN, gated residual (eq. Feed-Forward Updates).

AdaLN-Zero (DiT): the modulation Linear is zero-initialised, so each block starts as the
identity. ``k``: distinct conditions (1 for actions; 2 for semantic tokens, t = 0 and t_z).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from leapbot_lite.mot.config import MoTConfig
from leapbot_lite.mot.rope import apply_rope

LN_EPS = 1e-6  # every LayerNorm of the MoT blocks and the final layers
TIME_SCALE = 1000.0  # the embedding sees 1000 * t (DiT scale; t in [0, 1] would collapse it)


def modulate(x: torch.Tensor, shift: torch.Tensor, gamma: torch.Tensor) -> torch.Tensor:
    """AdaLN: ``gamma * x + beta`` with ``gamma = 1 + scale``, ``beta = shift`` (x LN'd)."""
    return x * gamma + shift


def timestep_sinusoid(t: torch.Tensor, dim: int = 256, max_period: float = 10000.0) -> torch.Tensor:
    """Sinusoidal features of ``TIME_SCALE * t``: t (...,) in [0, 1] -> (..., dim)."""
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, device=t.device) / half)
    args = (TIME_SCALE * t.float())[..., None] * freqs
    return torch.cat([torch.cos(args), torch.sin(args)], dim=-1)


class TimestepEmbedder(nn.Module):
    """e_t = MLP(sinusoid(1000 t)): t (...,) -> (..., d)."""

    def __init__(self, d: int, freq_dim: int = 256):
        super().__init__()
        self.freq_dim = freq_dim
        self.mlp = nn.Sequential(nn.Linear(freq_dim, d), nn.SiLU(), nn.Linear(d, d))
        for lin in (self.mlp[0], self.mlp[2]):
            nn.init.normal_(lin.weight, std=0.02)
            nn.init.zeros_(lin.bias)

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        return self.mlp(timestep_sinusoid(t, self.freq_dim))


def select_conditions(mod: torch.Tensor, select: torch.Tensor | None) -> torch.Tensor:
    """Per-token modulation: mod (b, k, m), select (n,) in [0, k) -> (b, n, m)."""
    return mod if select is None else mod[:, select]


class StreamLayer(nn.Module):
    """One stream's weights in one block (W_Q, W_K, W_V, W_O, cross-attention, FFN, AdaLN-Zero)."""

    def __init__(self, cfg: MoTConfig):
        super().__init__()
        d, inner = cfg.d_model, cfg.inner_dim
        self.heads, self.dim_head = cfg.heads, cfg.dim_head
        self.adaLN = nn.Sequential(nn.SiLU(), nn.Linear(d, 6 * d))
        self.norm1 = nn.LayerNorm(d, elementwise_affine=False, eps=LN_EPS)
        self.W_qkv = nn.Linear(d, 3 * inner)
        self.W_o = nn.Linear(inner, d)
        self.norm_x = nn.LayerNorm(d, eps=LN_EPS)
        self.W_q_x = nn.Linear(d, inner)
        self.W_kv_x = nn.Linear(d, 2 * inner)
        self.W_o_x = nn.Linear(inner, d)
        self.norm2 = nn.LayerNorm(d, elementwise_affine=False, eps=LN_EPS)
        hidden = round(cfg.mlp_ratio * d)
        self.ffn = nn.Sequential(nn.Linear(d, hidden), nn.GELU(approximate="tanh"),
                                 nn.Linear(hidden, d))
        nn.init.zeros_(self.adaLN[1].weight)  # AdaLN-Zero: identity block at init
        nn.init.zeros_(self.adaLN[1].bias)

    def _heads(self, x: torch.Tensor) -> torch.Tensor:  # (b, n, inner) -> (b, heads, n, dh)
        b, n, _ = x.shape
        return x.view(b, n, self.heads, self.dim_head).transpose(1, 2)

    def modulation(self, c: torch.Tensor, select: torch.Tensor | None) -> tuple[torch.Tensor, ...]:
        """c (b, k, d) timestep embeddings -> six (b, n or k, d) tensors: (shift, gamma, gate)
        for attention and for the FFN, gamma = 1 + scale (identity at AdaLN-Zero's init)."""
        m = select_conditions(self.adaLN(c), select).chunk(6, dim=-1)
        return m[0], 1 + m[1], m[2], m[3], 1 + m[4], m[5]

    def qkv(self, H: torch.Tensor, shift: torch.Tensor, gamma: torch.Tensor,
            rope: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """H (b, n, d) -> Q, K, V (b, heads, n, dh), RoPE on Q and K."""
        x = modulate(self.norm1(H), shift, gamma)
        b, n, _ = x.shape
        qkv = self.W_qkv(x).view(b, n, 3, self.heads, self.dim_head).permute(2, 0, 3, 1, 4)
        qk = apply_rope(qkv[:2], rope)  # Q and K rotated in one call: (2, b, heads, n, dh)
        return qk[0], qk[1], qkv[2]

    def merge(self, O: torch.Tensor) -> torch.Tensor:  # (b, heads, n, dh) -> (b, n, inner)
        b, _, n, _ = O.shape
        return O.transpose(1, 2).reshape(b, n, self.heads * self.dim_head)

    def after_attention(self, H: torch.Tensor, O: torch.Tensor, gate: torch.Tensor) -> torch.Tensor:
        """Gated residual of the self-attention output O (b, heads, n, dh)."""
        return H + gate * self.W_o(self.merge(O))

    def context_kv(self, C: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """This stream's cross-attention keys/values of the context C (b, n_c, d)."""
        k, v = self.W_kv_x(C).chunk(2, dim=-1)
        return self._heads(k), self._heads(v)

    def cross_masked(self, H: torch.Tensor, ctx_kv: tuple[torch.Tensor, torch.Tensor],
                     attn_mask: torch.Tensor | None) -> torch.Tensor:
        """H + CrossAttn(LN(H), C); ``attn_mask`` bool or additive ``(b, 1, 1, n_c)``, or None."""
        q = self._heads(self.W_q_x(self.norm_x(H)))
        O = F.scaled_dot_product_attention(q, *ctx_kv, attn_mask=attn_mask)
        return H + self.W_o_x(self.merge(O))

    def feed_forward(self, H: torch.Tensor, shift: torch.Tensor, gamma: torch.Tensor,
                     gate: torch.Tensor) -> torch.Tensor:
        return H + gate * self.ffn(modulate(self.norm2(H), shift, gamma))


class MoTBlock(nn.Module):
    """One asymmetric MoT block: stream ``s`` (semantic) and stream ``a`` (action)."""

    def __init__(self, cfg: MoTConfig):
        super().__init__()
        self.s = StreamLayer(cfg)
        self.a = StreamLayer(cfg)

    def forward(self, H_s: torch.Tensor, H_a: torch.Tensor, c_s: torch.Tensor,
                sel_s: torch.Tensor | None, c_a: torch.Tensor, rope_s: torch.Tensor,
                rope_a: torch.Tensor, M: torch.Tensor, C: torch.Tensor,
                ctx_mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Joint forward of H_s (b, n_s, d) and H_a (b, n_a, d); c_s (b, k, d) is indexed per
        token by sel_s (n_s,), M (n_s + n_a, n_s + n_a) bool, ctx_mask (b, n_c) bool."""
        n_s = H_s.shape[1]
        m_s = self.s.modulation(c_s, sel_s)
        m_a = self.a.modulation(c_a, None)
        q_s, k_s, v_s = self.s.qkv(H_s, m_s[0], m_s[1], rope_s)
        q_a, k_a, v_a = self.a.qkv(H_a, m_a[0], m_a[1], rope_a)
        # eq. Attn_asym: one softmax over the concatenated sequence, M blocks s -> a.
        O = F.scaled_dot_product_attention(torch.cat([q_s, q_a], 2), torch.cat([k_s, k_a], 2),
                                           torch.cat([v_s, v_a], 2), attn_mask=M)
        H_s = self.s.after_attention(H_s, O[:, :, :n_s], m_s[2])
        H_a = self.a.after_attention(H_a, O[:, :, n_s:], m_a[2])
        H_s = self.s.cross_masked(H_s, self.s.context_kv(C), ctx_mask[:, None, None, :])
        H_a = self.a.cross_masked(H_a, self.a.context_kv(C), ctx_mask[:, None, None, :])
        H_s = self.s.feed_forward(H_s, *m_s[3:])
        H_a = self.a.feed_forward(H_a, *m_a[3:])
        return H_s, H_a


class FinalLayer(nn.Module):
    """Velocity readout: AdaLN (shift, scale) + Linear, zero-initialised (DiT FinalLayer)."""

    def __init__(self, d: int, out: int):
        super().__init__()
        self.norm = nn.LayerNorm(d, elementwise_affine=False, eps=LN_EPS)
        self.adaLN = nn.Sequential(nn.SiLU(), nn.Linear(d, 2 * d))
        self.linear = nn.Linear(d, out)
        for lin in (self.adaLN[1], self.linear):
            nn.init.zeros_(lin.weight)
            nn.init.zeros_(lin.bias)

    def modulation(self, c: torch.Tensor, select: torch.Tensor | None = None):
        """c (b, k, d) -> (shift, gamma = 1 + scale), each (b, n or k, d)."""
        shift, scale = select_conditions(self.adaLN(c), select).chunk(2, dim=-1)
        return shift, 1 + scale

    def readout(self, H: torch.Tensor, shift: torch.Tensor, gamma: torch.Tensor) -> torch.Tensor:
        return self.linear(modulate(self.norm(H), shift, gamma))

    def forward(self, H: torch.Tensor, c: torch.Tensor, select: torch.Tensor | None = None):
        """H (b, n, d), c (b, k, d) -> (b, n, out)."""
        return self.readout(H, *self.modulation(c, select))


class FutureHead(nn.Module):
    """Appendix "Future Semantic Head": g(H_s^L) = MLP(LN(H_s^L) + e_tau) on the final anchor
    tokens, the token of frame ``tau`` predicting future frame ``tau`` at its position."""

    def __init__(self, d: int, n_frames: int, out: int):
        super().__init__()
        self.norm = nn.LayerNorm(d)
        self.e_tau = nn.Embedding(n_frames, d)
        self.mlp = nn.Sequential(nn.Linear(d, d), nn.GELU(approximate="tanh"), nn.Linear(d, out))
        nn.init.normal_(self.e_tau.weight, std=0.02)

    def forward(self, H: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
        """H (b, n, d), tau (n,) frame index of each token -> (b, n, out)."""
        return self.mlp(self.norm(H) + self.e_tau(tau))
