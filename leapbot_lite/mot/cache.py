"""Inference with a static semantic cache, and joint denoising of both streams (the baseline).

Appendix "Inference with Static Semantic Cache": ``H_s,cache = f_sem(o_0, c)`` is computed
once per observation; every Euler step then runs the action stream only, with
``MHA(Q_a, [K_s,cache; K_a], [V_s,cache; V_a])``. The cache holds per layer the anchor keys /
values after RoPE and the action stream's cross-attention K/V of the context; steps never
write into it. Anchor tokens attend only to anchors at t = 0, so with the ``parity`` mask
cached inference equals the joint forward; with the ``paper`` mask the action stream also read
future tokens in training, so the two differ by design.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from leapbot_lite.config import check
from leapbot_lite.mot.blocks import LN_EPS
from leapbot_lite.mot.flow import FlowScheduler, euler_sample, randn_like
from leapbot_lite.mot.masks import ANCHOR


@dataclass(frozen=True)
class SemanticCache:
    """Per-layer anchor K/V (b, heads, n_anchor, dh) and action cross-attention K/V of C."""

    kv: tuple[tuple[torch.Tensor, torch.Tensor], ...]
    ctx_kv: tuple[tuple[torch.Tensor, torch.Tensor], ...]
    ctx_mask: torch.Tensor           # (b, n_c) bool
    action_mask: torch.Tensor        # (n_a, n_anchor + n_a) bool: rows of M the actions use

    @property
    def batch(self) -> int:
        return self.ctx_mask.shape[0]


def build_semantic_cache(model, z_obs: torch.Tensor, context: dict) -> SemanticCache:
    """Run the semantic stream once on ``z_obs (b, V, t, h, w, d_z)``; keep its per-layer K/V."""
    cfg = model.cfg
    model.check_latents(z_obs, "z_obs")
    b = z_obs.shape[0]
    model.check_context(context, b)
    C, ctx_mask = model.encode_context(context)
    H_s = model.embed_semantic(z_obs, ANCHOR)
    c_s = model.semantic_conditions(None, b, z_obs.device)  # t = 0 for anchor tokens
    M, _ = model.mask(0)  # the model's own mask (a subclass may override it), no future tokens
    M = M.to(z_obs.device)
    M_ss = sdpa_mask(M[: cfg.n_anchor, : cfg.n_anchor], H_s.dtype)
    ctx_attn = sdpa_mask(ctx_mask[:, None, None, :], H_s.dtype)
    kv, ctx_kv = [], []
    for i, blk in enumerate(model.blocks):
        m_s = blk.s.modulation(c_s, None)
        q, k, v = blk.s.qkv(H_s, m_s[0], m_s[1], model.rope_anchor)
        kv.append((k, v))
        ctx_kv.append(blk.a.context_kv(C))
        if i < len(model.blocks) - 1:  # the last layer's semantic update is never read
            O = F.scaled_dot_product_attention(q, k, v, attn_mask=M_ss)
            H_s = blk.s.after_attention(H_s, O, m_s[2])
            H_s = blk.s.cross_masked(H_s, blk.s.context_kv(C), ctx_attn)
            H_s = blk.s.feed_forward(H_s, *m_s[3:])
    return SemanticCache(tuple(kv), tuple(ctx_kv), ctx_mask, M[cfg.n_anchor:])


def sdpa_mask(mask: torch.Tensor, dtype: torch.dtype) -> torch.Tensor | None:
    """A boolean mask (True = may attend) as SDPA reads it without converting, same result:
    None when all True, else the additive 0 / -inf mask in ``dtype``."""
    if bool(mask.all()):
        return None
    return torch.zeros(mask.shape, dtype=dtype, device=mask.device).masked_fill(~mask, float("-inf"))


class CachedActionStream:
    """One chunk's action-only steps against ``cache``: per layer K/V buffers ``(b, heads,
    n_anchor + n_a, dh)``, the cached rows copied once, the action rows overwritten each step.

    ``velocity`` is ``StreamLayer``'s qkv / attention / cross-attention / FFN sequence with its
    weights and the RoPE tables gathered once per chunk and called functionally: the same
    kernels on the same operands, so the same bits, with fewer calls per Euler step (RoPE as
    ``x * C + swap(x) * S``, where ``swap`` exchanges each pair and S carries the sign)."""

    def __init__(self, model, cache: SemanticCache):
        self.model, self.cache = model, cache
        dtype = cache.kv[0][0].dtype
        self.self_mask = sdpa_mask(cache.action_mask, dtype)
        self.ctx_mask = sdpa_mask(cache.ctx_mask[:, None, None, :], dtype)
        n_a = model.cfg.horizon
        self.kv = []
        for k_s, v_s in cache.kv:
            b, heads, n_s, dh = k_s.shape
            K, V = k_s.new_empty(b, heads, n_s + n_a, dh), v_s.new_empty(b, heads, n_s + n_a, dh)
            K[:, :, :n_s], V[:, :, :n_s] = k_s, v_s
            self.kv.append((K, V, K[:, :, n_s:], V[:, :, n_s:]))
        cos, sin = model.rope_a.to(dtype)  # (n_a, dh / 2) each
        self.rope_c = torch.stack([cos, cos], -1).flatten(-2)   # (n_a, dh): [c, c] per pair
        self.rope_s = torch.stack([-sin, sin], -1).flatten(-2)  # [-s, s] against [x2, x1]
        self.layers = [_action_weights(blk.a) for blk in model.blocks]

    def _rope(self, x: torch.Tensor) -> torch.Tensor:
        """``apply_rope(x, rope_a)`` for x (..., n_a, dh), the same bits."""
        swapped = x.unflatten(-1, (-1, 2)).flip(-1).flatten(-2)
        return x * self.rope_c + swapped * self.rope_s

    def velocity(self, a_t: torch.Tensor, t_a: torch.Tensor) -> torch.Tensor:
        model, cfg, cache = self.model, self.model.cfg, self.cache
        b = cache.batch
        if tuple(a_t.shape) != (b, cfg.horizon, cfg.action_dim):
            check(False, "a_t", f"shape ({b}, {cfg.horizon}, {cfg.action_dim})", tuple(a_t.shape))
        mods, final = action_modulations(model, t_a)  # per block (beta, gamma, gate) x 2
        n, d, heads, dh = cfg.horizon, cfg.d_model, cfg.heads, cfg.dim_head
        inner = heads * dh
        H = F.linear(a_t, model.proj_a.weight, model.proj_a.bias)  # H_a = Linear(a^t)
        # K_a, V_a: views of the last n_a rows of K, V; the first rows hold K_s,cache, V_s,cache
        for w, m, (K, V, K_a, V_a), ckv in zip(self.layers, mods, self.kv, cache.ctx_kv):
            (W_qkv, b_qkv, W_o, b_o, ln_x_w, ln_x_b, W_qx, b_qx, W_ox, b_ox,
             W_1, b_1, W_2, b_2) = w
            beta1, gamma1, gate1, beta2, gamma2, gate2 = m
            # AdaLN(H, t) = gamma(t) * LN(H) + beta(t); Q, K, V; 1D RoPE on Q and K
            x = F.layer_norm(H, (d,), None, None, LN_EPS) * gamma1 + beta1
            qkv = F.linear(x, W_qkv, b_qkv).view(b, n, 3, heads, dh).permute(2, 0, 3, 1, 4)
            qk = self._rope(qkv[:2])
            K_a.copy_(qk[1])
            V_a.copy_(qkv[2])
            # MHA(Q_a, [K_s,cache; K_a], [V_s,cache; V_a]); residual gated as in DiT's AdaLN-Zero
            O = F.scaled_dot_product_attention(qk[0], K, V, attn_mask=self.self_mask)
            H = H + gate1 * F.linear(O.transpose(1, 2).reshape(b, n, inner), W_o, b_o)
            # CrossAttn(LN(H), C) against the cached context K/V, plain residual
            q = F.linear(F.layer_norm(H, (d,), ln_x_w, ln_x_b, LN_EPS), W_qx, b_qx)
            O = F.scaled_dot_product_attention(q.view(b, n, heads, dh).transpose(1, 2), *ckv,
                                               attn_mask=self.ctx_mask)
            H = H + F.linear(O.transpose(1, 2).reshape(b, n, inner), W_ox, b_ox)
            # FFN(AdaLN(H, t)), gated residual
            x = F.layer_norm(H, (d,), None, None, LN_EPS) * gamma2 + beta2
            H = H + gate2 * F.linear(F.gelu(F.linear(x, W_1, b_1), approximate="tanh"), W_2, b_2)
        beta, gamma = final  # the final layer's AdaLN, then the velocity readout u^a
        x = F.layer_norm(H, (d,), None, None, LN_EPS) * gamma + beta
        return F.linear(x, model.final_a.linear.weight, model.final_a.linear.bias)


def _action_weights(a) -> tuple[torch.Tensor, ...]:
    """A ``StreamLayer``'s weights in the order ``CachedActionStream.velocity`` reads them."""
    lins = (a.W_qkv, a.W_o, a.norm_x, a.W_q_x, a.W_o_x, a.ffn[0], a.ffn[2])
    return tuple(t for lin in lins for t in (lin.weight, lin.bias))


_MODULATIONS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # model -> {key: terms}


def action_modulations(model, t_a: torch.Tensor):
    """The action stream's AdaLN-Zero terms at ``t_a (b,)``: per block the six (b, 1, d)
    tensors (beta = shift, gamma = 1 + scale, gate; for attention, then for the FFN), and the
    final layer's (beta, gamma). Without autograd they are memoised per (t, the in-place
    versions of the weights they read)."""
    def compute():
        c_a = model.t_embed_a(t_a)[:, None]
        return ([blk.a.modulation(c_a, None) for blk in model.blocks],
                model.final_a.modulation(c_a))

    if torch.is_grad_enabled():  # terms with an autograd graph are never shared
        return compute()
    adaln = [blk.a.adaLN[1] for blk in model.blocks] + [model.final_a.adaLN[1]]
    params = [*model.t_embed_a.parameters()] + [p for lin in adaln for p in (lin.weight, lin.bias)]
    key = (t_a.cpu().numpy().tobytes(), tuple(t_a.shape), str(t_a.dtype), str(t_a.device),
           tuple(p._version for p in params))
    memo = _MODULATIONS.setdefault(model, {})
    if key not in memo:
        if len(memo) >= 256:
            memo.clear()
        memo[key] = compute()
    return memo[key]


def action_velocity(model, cache: SemanticCache, a_t: torch.Tensor,
                    t_a: torch.Tensor) -> torch.Tensor:
    """u^a(a^t, H_s,cache, c, t): the action stream alone against the cache -> (b, H, A)."""
    return CachedActionStream(model, cache).velocity(a_t, t_a)


def _noise(shape, generator, device) -> torch.Tensor:
    return randn_like(torch.empty(shape, device=device), generator)


@torch.no_grad()
def sample_actions(model, z_obs: torch.Tensor, context: dict, steps: int | None = None,
                   generator: torch.Generator | None = None, cache: SemanticCache | None = None,
                   noise: torch.Tensor | None = None, temperature: float = 1.0) -> torch.Tensor:
    """Cached inference: build (or reuse) the cache, then ``steps`` action-only Euler steps
    from ``temperature * noise`` (drawn from ``generator`` unless given) -> (b, H, A)."""
    cfg = model.cfg
    steps = cfg.euler_steps if steps is None else steps
    cache = cache if cache is not None else build_semantic_cache(model, z_obs, context)
    b = cache.batch
    x = noise if noise is not None else _noise((b, cfg.horizon, cfg.action_dim), generator,
                                               z_obs.device)
    x = x * temperature if temperature != 1.0 else x
    grid = FlowScheduler(cfg.shift).grid(steps, z_obs.device)
    return euler_sample(CachedActionStream(model, cache).velocity, x, grid)


@torch.no_grad()
def sample_joint(model, z_obs: torch.Tensor, context: dict, steps: int | None = None,
                 generator: torch.Generator | None = None, noise: torch.Tensor | None = None,
                 noise_z: torch.Tensor | None = None,
                 temperature: float = 1.0) -> tuple[torch.Tensor, torch.Tensor]:
    """Joint denoising of both streams, a full joint forward per step (the actions' noise
    drawn first) -> (actions (b, H, A), z_future (b, V, t, h, w, d_z))."""
    cfg = model.cfg
    steps = cfg.euler_steps if steps is None else steps
    b = z_obs.shape[0]
    a = noise if noise is not None else _noise((b, cfg.horizon, cfg.action_dim), generator,
                                               z_obs.device)
    z = noise_z if noise_z is not None else _noise(z_obs.shape, generator, z_obs.device)
    a, z = (a * temperature, z * temperature) if temperature != 1.0 else (a, z)
    grid = FlowScheduler(cfg.shift).grid(steps, z_obs.device)
    for k in range(steps):
        t = grid[k].expand(b)
        out = model(z_obs, z, a, t, t, context)
        dt = grid[k + 1] - grid[k]
        a, z = a + dt * out["v_a"], z + dt * out["v_s"]
    return a, z
