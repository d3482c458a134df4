"""``WorldActionMoT``: the asymmetric Mixture-of-Transformers (Anchor DiT + Action DiT).

Inputs (``V`` views, grid ``(t, h, w)``): ``z_obs`` (b, V, t, h, w, d_z) clean current latents
(anchor); ``z_fut_t`` (same shape) or None, noisy future latents; ``a_t`` (b, H, A) noisy
actions; ``t_z``, ``t_a`` (b,); ``context``: ``text`` (b, n_text, text_dim), optional
``text_mask`` (b, n_text) bool, ``proprio`` (b, proprio_dim).

Tokens: semantic ``H_s = Proj(Norm(z)) + e_view + e_type`` (eq. "View-Aware Residual
Conditioning"), 3D RoPE, anchors modulated with t = 0 and future tokens with t_z; action
``H_a = Linear(a^t)``, 1D RoPE, modulated with t_a; context ``C = [Linear(text);
Linear(proprio)]``, cross-attended by both streams.

``forward`` returns ``dict(v_s, v_a, z_future_hat, h_a)``: u^s on the future tokens (None
without them), u^a, the future head's prediction of ``z_fut`` from the final anchor tokens, and
the action stream's last hidden states ``h_a (b, H, d)`` (``policy.objects``).
"""

from __future__ import annotations

import torch
from torch import nn

from leapbot_lite.config import check
from leapbot_lite.mot.blocks import FinalLayer, FutureHead, MoTBlock, TimestepEmbedder
from leapbot_lite.mot.config import MoTConfig
from leapbot_lite.mot.masks import ANCHOR, FUTURE, build_mask
from leapbot_lite.mot.rope import rope_1d_angles, rope_3d_angles, rope_tables, semantic_positions

# Parameter-name prefixes of each branch (for counting and for the inference path).
SEMANTIC_PREFIXES = ("norm_z", "proj_s", "e_view", "e_type", "t_embed_s", "final_s",
                     "future_head")
ACTION_PREFIXES = ("proj_a", "t_embed_a", "final_a")
SHARED_PREFIXES = ("text_proj", "proprio_proj")


def patchify(z: torch.Tensor, patch: tuple[int, int]) -> torch.Tensor:
    """(b, V, t, h, w, d_z) -> (b, V*t*h'*w', ph*pw*d_z); tokens in (view, frame, row, col)."""
    b, V, t, h, w, dz = z.shape
    ph, pw = patch
    z = z.reshape(b, V, t, h // ph, ph, w // pw, pw, dz).permute(0, 1, 2, 3, 5, 4, 6, 7)
    return z.reshape(b, -1, ph * pw * dz)


class WorldActionMoT(nn.Module):
    """Anchor DiT (semantic stream ``s``) and Action DiT (action stream ``a``) in one stack."""

    def __init__(self, cfg: MoTConfig):
        super().__init__()
        self.cfg = cfg
        d = cfg.d_model
        t, h, w = cfg.token_grid
        self.norm_z = nn.LayerNorm(cfg.d_z)
        self.proj_s = nn.Linear(cfg.token_dim, d)
        self.e_view = nn.Embedding(cfg.n_views, d)
        self.e_type = nn.Embedding(2, d)  # ANCHOR, FUTURE
        self.proj_a = nn.Linear(cfg.action_dim, d)
        self.text_proj = nn.Linear(cfg.text_dim, d)
        self.proprio_proj = nn.Linear(cfg.proprio_dim, d)
        self.t_embed_s = TimestepEmbedder(d)
        self.t_embed_a = TimestepEmbedder(d)
        self.blocks = nn.ModuleList(MoTBlock(cfg) for _ in range(cfg.depth))
        self.final_s = FinalLayer(d, cfg.token_dim)
        self.final_a = FinalLayer(d, cfg.action_dim)
        self.future_head = FutureHead(d, t, cfg.token_dim)
        for emb in (self.e_view, self.e_type):
            nn.init.normal_(emb.weight, std=0.02)
        # Fixed tables: RoPE angles, per-token view / frame indices
        pos_obs = semantic_positions(cfg.n_views, t, h, w)
        pos_fut = semantic_positions(cfg.n_views, t, h, w, t_offset=t)
        hd, theta = cfg.dim_head, cfg.rope_theta
        for name, angles in (("rope_anchor", rope_3d_angles(pos_obs, hd, theta)),
                             ("rope_future", rope_3d_angles(pos_fut, hd, theta)),
                             ("rope_a", rope_1d_angles(torch.arange(cfg.horizon), hd, theta))):
            self.register_buffer(name, rope_tables(angles), persistent=False)  # (2, n, dh / 2)
        view_index = torch.arange(cfg.n_views).repeat_interleave(cfg.n_anchor // cfg.n_views)
        self.register_buffer("view_index", view_index, persistent=False)
        self.register_buffer("frame_index", pos_obs[:, 0].clone(), persistent=False)

    def check_latents(self, z: torch.Tensor, name: str) -> None:
        c = self.cfg
        want = (c.n_views, *c.grid, c.d_z)
        check(z.ndim == 6 and tuple(z.shape[1:]) == want, name,
              f"shape (b, {', '.join(map(str, want))}) = (b, V, t, h, w, d_z)", tuple(z.shape))

    def check_context(self, context: dict, b: int) -> None:
        c = self.cfg
        check(isinstance(context, dict) and "text" in context and "proprio" in context,
              "context", "a dict with 'text' and 'proprio' (and optional 'text_mask')",
              type(context).__name__ if not isinstance(context, dict) else sorted(context))
        text, proprio = context["text"], context["proprio"]
        check(text.ndim == 3 and text.shape[0] == b and text.shape[2] == c.text_dim,
              "context['text']", f"shape ({b}, n_text, {c.text_dim})", tuple(text.shape))
        check(tuple(proprio.shape) == (b, c.proprio_dim), "context['proprio']",
              f"shape ({b}, {c.proprio_dim})", tuple(proprio.shape))
        mask = context.get("text_mask")
        if mask is not None:
            check(tuple(mask.shape) == tuple(text.shape[:2]) and mask.dtype == torch.bool,
                  "context['text_mask']", f"a bool tensor of shape {tuple(text.shape[:2])}",
                  (tuple(mask.shape), str(mask.dtype)))

    def encode_context(self, context: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """C (b, n_text + 1, d) = [Linear(text); Linear(proprio)] and its validity mask (b, n_c)."""
        text, proprio = context["text"], context["proprio"]
        b, n_text = text.shape[:2]
        mask = context.get("text_mask")
        if mask is None:
            mask = torch.ones(b, n_text, dtype=torch.bool, device=text.device)
        C = torch.cat([self.text_proj(text), self.proprio_proj(proprio)[:, None]], dim=1)
        ctx_mask = torch.cat([mask, torch.ones(b, 1, dtype=torch.bool, device=mask.device)], 1)
        return C, ctx_mask

    def patchify(self, z: torch.Tensor) -> torch.Tensor:
        return patchify(z, self.cfg.patch)

    def unpatchify(self, x: torch.Tensor) -> torch.Tensor:
        """Inverse of ``patchify``: (b, n, ph*pw*d_z) -> (b, V, t, h, w, d_z)."""
        c = self.cfg
        (t, h, w), (ph, pw) = c.token_grid, c.patch
        x = x.reshape(x.shape[0], c.n_views, t, h, w, ph, pw, c.d_z).permute(0, 1, 2, 3, 5, 4, 6, 7)
        return x.reshape(x.shape[0], c.n_views, t, h * ph, w * pw, c.d_z)

    def embed_semantic(self, z: torch.Tensor, kind: int) -> torch.Tensor:
        """H_s = Proj(Norm(z)) + e_view + e_type for z (b, V, t, h, w, d_z) -> (b, n, d)."""
        kind_index = torch.full((1,), kind, dtype=torch.long, device=z.device)
        return (self.proj_s(self.patchify(self.norm_z(z))) + self.e_view(self.view_index)
                + self.e_type(kind_index))

    def semantic_conditions(self, t_z: torch.Tensor | None, b: int, device) -> torch.Tensor:
        """c_s (b, k, d): row 0 = e_t at t = 0 (anchor), row 1 = e_t at t_z (future), if given."""
        zeros = torch.zeros(b, device=device)
        t = zeros[:, None] if t_z is None else torch.stack([zeros, t_z.to(zeros.dtype)], dim=1)
        return self.t_embed_s(t)

    def mask(self, n_future: int) -> tuple[torch.Tensor, torch.Tensor]:
        """M (S, S) bool and token types (S,) for this config with ``n_future`` future tokens."""
        c = self.cfg
        return build_mask(c.mask_variant, c.n_anchor, n_future, c.horizon)

    def forward(self, z_obs: torch.Tensor, z_fut_t: torch.Tensor | None, a_t: torch.Tensor,
                t_z: torch.Tensor | None, t_a: torch.Tensor, context: dict) -> dict:
        """Joint forward of both streams; see the module docstring for shapes."""
        c = self.cfg
        self.check_latents(z_obs, "z_obs")
        b = z_obs.shape[0]
        check(tuple(a_t.shape) == (b, c.horizon, c.action_dim), "a_t",
              f"shape ({b}, {c.horizon}, {c.action_dim})", tuple(a_t.shape))
        check(tuple(t_a.shape) == (b,), "t_a", f"shape ({b},)", tuple(t_a.shape))
        if z_fut_t is not None:
            self.check_latents(z_fut_t, "z_fut_t")
            check(z_fut_t.shape[0] == b, "z_fut_t", f"batch {b}", z_fut_t.shape[0])
            check(t_z is not None and tuple(t_z.shape) == (b,), "t_z", f"shape ({b},)",
                  None if t_z is None else tuple(t_z.shape))
        self.check_context(context, b)
        C, ctx_mask = self.encode_context(context)

        n_anchor = c.n_anchor
        H_s = self.embed_semantic(z_obs, ANCHOR)
        rope_s = self.rope_anchor
        if z_fut_t is not None:
            H_s = torch.cat([H_s, self.embed_semantic(z_fut_t, FUTURE)], dim=1)
            rope_s = torch.cat([rope_s, self.rope_future], dim=1)
        n_future = H_s.shape[1] - n_anchor
        M, types = self.mask(n_future)
        M = M.to(z_obs.device)
        sel_s = types[: H_s.shape[1]].to(z_obs.device)   # 0 -> t = 0 row, 1 -> t_z row
        c_s = self.semantic_conditions(t_z if n_future else None, b, z_obs.device)
        c_a = self.t_embed_a(t_a)[:, None]
        H_a = self.proj_a(a_t)
        for blk in self.blocks:
            H_s, H_a = blk(H_s, H_a, c_s, sel_s, c_a, rope_s, self.rope_a, M, C, ctx_mask)

        v_a = self.final_a(H_a, c_a)
        v_s = None
        if n_future:
            v_s = self.unpatchify(self.final_s(H_s[:, n_anchor:], c_s, sel_s[n_anchor:]))
        z_future_hat = self.unpatchify(self.future_head(H_s[:, :n_anchor], self.frame_index))
        return {"v_s": v_s, "v_a": v_a, "z_future_hat": z_future_hat, "h_a": H_a}


def branch_of(name: str) -> str:
    """'semantic' (Anchor DiT), 'action' (Action DiT) or 'shared' for a parameter name."""
    parts = name.split(".")
    if parts[0] == "blocks":
        return {"s": "semantic", "a": "action"}[parts[2]]
    if parts[0].startswith(SEMANTIC_PREFIXES):
        return "semantic"
    if parts[0].startswith(ACTION_PREFIXES):
        return "action"
    if parts[0].startswith(SHARED_PREFIXES):
        return "shared"
    raise KeyError(f"parameter {name!r} belongs to no branch")


def inference_parameter(name: str, depth: int) -> bool:
    """Whether cached inference uses this parameter: not the semantic readout nor the future
    head, and in the last block only the semantic modulation and W_qkv (for K, V)."""
    if branch_of(name) != "semantic":
        return True
    parts = name.split(".")
    if parts[0] in ("final_s", "future_head"):
        return False
    if parts[0] == "blocks" and int(parts[1]) == depth - 1:
        return parts[3] in ("adaLN", "W_qkv")
    return True


def count_parameters(model: WorldActionMoT) -> dict[str, int]:
    """Parameter counts: per branch, shared, total, the inference path, and the per-block
    AdaLN-Zero modulation Linears (``adaln``)."""
    out = {"anchor_dit": 0, "action_dit": 0, "shared": 0, "inference_path": 0, "adaln": 0}
    key = {"semantic": "anchor_dit", "action": "action_dit", "shared": "shared"}
    for name, p in model.named_parameters():
        out[key[branch_of(name)]] += p.numel()
        if inference_parameter(name, model.cfg.depth):
            out["inference_path"] += p.numel()
        if name.startswith("blocks.") and ".adaLN." in name:
            out["adaln"] += p.numel()
    out["total"] = out["anchor_dit"] + out["action_dit"] + out["shared"]
    return out


@torch.no_grad()
def jitter_parameters_(model: nn.Module, std: float = 0.05, seed: int = 0) -> nn.Module:
    """Add seeded Gaussian noise to every parameter, in place, so that invariance checks do not
    pass trivially on AdaLN-Zero's identity init (tests and notebook)."""
    g = torch.Generator().manual_seed(seed)
    for p in model.parameters():
        p.add_(std * torch.randn(p.shape, generator=g).to(p.device, p.dtype))
    return model
