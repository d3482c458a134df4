"""The Isotropic Semantic Autoencoder (paper Sec. "Diffusion-Friendly Semantic Autoencoding",
appendix "Model Architecture"; Table 4 ``tab:main_ablation`` ablates its SIGReg term).

One view's JEPA tokens ``F^(v)`` ``(b, n, d)`` (``n = t' * h * w`` flattened) go through a
transformer encoder that predicts a Gaussian posterior per token and a transformer decoder that
reconstructs the tokens. The same weights serve every camera view (no view-specific
parameters; camera identity is added downstream by the MoT's view embeddings)::

    mu, log sigma^2 = Enc_phi(F^(v)),   z^(v) ~ N(mu, sigma^2)
    F_hat^(v) = Dec_psi(z^(v))
    L_rec = ||F_hat - F||^2 + lambda_cos E[1 - cos(F_hat, F)]
    L_KL  = KL(q_phi(z | F) || N(0, I))
    L_iso = R_SIGReg(z)
    L_ISAE = L_rec + beta(step) L_KL + lambda_iso L_iso

``beta`` is warmed up linearly from 0 to ``beta_max`` over the first 20 % of training (appendix
"Training Objectives"), via the engine hook ``on_step_start(step, total_steps)``.

Conventions the paper leaves open: the tokens are standardised per channel with the buffers
``token_mean`` / ``token_std`` ``(d,)`` inside :meth:`ISAE.encode` / :meth:`ISAE.decode`;
``L_rec`` is on standardised tokens, the squared error averaged over channels; ``L_KL`` is summed
over ``d_z`` and averaged over tokens; SIGReg sees every token's row, ``(b * n, d_z)``.
``beta_max``, ``lambda_cos``, ``lambda_iso`` and the width are this project's values.

``sigreg_input``: SIGReg on ``mu`` (default), the deterministic latent the flow model is trained
on, or on the sampled ``z`` (``"z"``, the paper's literal ``R_SIGReg(z)``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import torch
import torch.nn.functional as nnf
from torch import nn

from leapbot_lite.config import ConfigError, check, get_scale
from leapbot_lite.isae.sigreg import SIGReg, SIGRegConfig


# The presets, per scale (the fields they set; the dataclass defaults otherwise). toy / small:
# fewer SIGReg slices than the paper's 1024 (cost rows x slices x knots).
# paper: appendix Table "Architecture hyperparameters": d_z 96, 3 + 3 blocks, 16 heads, FFN 2048,
# V-JEPA width 1664; SIGReg 1024 projections. Width 1024 = 16 heads x 64 is ours.
PRESETS = {
    "toy": dict(d=64, d_z=8, width=64, enc_layers=1, dec_layers=1, heads=4, ffn=128,
                sigreg_slices=128, sigreg_max_rows=512),
    "small": dict(d=128, d_z=32, width=128, enc_layers=2, dec_layers=2, heads=4, ffn=256,
                  sigreg_slices=256, sigreg_max_rows=1024),
    "paper": dict(d=1664, d_z=96, width=1024, enc_layers=3, dec_layers=3, heads=16, ffn=2048,
                  sigreg_slices=1024, sigreg_max_rows=4096),
}


@dataclass
class ISAEConfig:
    """Architecture and loss weights of the ISAE. ``preset(scale)``: toy / small / paper."""

    d: int = 64  # JEPA token width D (set from the feature extractor's ``dim`` by the stage)
    d_z: int = 8  # latent width (paper: 96)
    width: int = 64  # transformer model width (not stated in the paper)
    enc_layers: int = 1  # paper: 3
    dec_layers: int = 1  # paper: 3
    heads: int = 4  # paper: 16
    ffn: int = 128  # paper: 2048
    dropout: float = 0.0
    lambda_cos: float = 1.0
    beta_max: float = 1e-3
    kl_warmup_frac: float = 0.2  # paper: first 20 % of training
    lambda_iso: float = 0.05
    sigreg_input: str = "mu"  # "mu" (the deterministic latent) or "z" (paper's literal R(z))
    sigreg_slices: int = 256  # paper: 1024
    sigreg_knots: int = 17
    sigreg_t_max: float = 3.0
    sigreg_max_rows: int = 1024
    sigreg_seed: int = 0
    logvar_min: float = -12.0
    logvar_max: float = 6.0

    def __post_init__(self):
        for name in ("d", "d_z", "width", "enc_layers", "dec_layers", "heads", "ffn"):
            check(int(getattr(self, name)) >= 1, name, ">= 1", getattr(self, name))
        check(
            self.width % self.heads == 0, "width", f"a multiple of heads={self.heads}", self.width
        )
        check(self.d_z <= self.d, "d_z", f"<= d={self.d} (a bottleneck)", self.d_z)
        check(0.0 <= self.dropout < 1.0, "dropout", "in [0, 1)", self.dropout)
        for name in ("lambda_cos", "beta_max", "lambda_iso"):
            check(getattr(self, name) >= 0, name, ">= 0", getattr(self, name))
        check(0.0 <= self.kl_warmup_frac <= 1.0, "kl_warmup_frac", "in [0, 1]", self.kl_warmup_frac)
        check(self.sigreg_input in ("z", "mu"), "sigreg_input", "'z' or 'mu'", self.sigreg_input)
        check(
            self.logvar_min < self.logvar_max,
            "logvar_min",
            f"< logvar_max={self.logvar_max}",
            self.logvar_min,
        )
        self.sigreg_config()  # validates the SIGReg fields

    def sigreg_config(self) -> SIGRegConfig:
        return SIGRegConfig(
            num_slices=self.sigreg_slices,
            knots=self.sigreg_knots,
            t_max=self.sigreg_t_max,
            max_rows=self.sigreg_max_rows,
            seed=self.sigreg_seed,
        )

    @classmethod
    def preset(cls, scale: str | None = None, **overrides) -> ISAEConfig:
        scale = get_scale(scale)
        names = {f.name for f in fields(cls)}
        for k in overrides:
            check(k in names, "ISAEConfig field", f"one of {sorted(names)}", k)
        return cls(**{**PRESETS[scale], **overrides})


def beta_at(step: int, total_steps: int, beta_max: float, warmup_frac: float = 0.2) -> float:
    """Linear KL warm-up: 0 at step 0, ``beta_max`` from ``warmup_frac * total_steps`` on."""
    warm = warmup_frac * total_steps
    if warm <= 0:
        return float(beta_max)
    return float(beta_max) * min(1.0, max(0, step) / warm)


def sinusoidal_positions(n: int, width: int, device=None) -> torch.Tensor:
    """Fixed 1-D sinusoidal encoding ``(n, width)`` of the flattened token index."""
    pos = torch.arange(n, dtype=torch.float32, device=device)[:, None]
    half = width // 2
    freq = torch.exp(
        -math.log(10000.0) * torch.arange(half, dtype=torch.float32, device=device) / max(1, half)
    )
    enc = torch.zeros(n, width, device=device)
    enc[:, 0 : 2 * half : 2] = torch.sin(pos * freq)
    enc[:, 1 : 2 * half : 2] = torch.cos(pos * freq)
    return enc


def _stack(width: int, heads: int, ffn: int, layers: int, dropout: float) -> nn.TransformerEncoder:
    layer = nn.TransformerEncoderLayer(
        width, heads, ffn, dropout=dropout, activation="gelu", batch_first=True, norm_first=True
    )
    return nn.TransformerEncoder(
        layer, layers, norm=nn.LayerNorm(width), enable_nested_tensor=False
    )


class ISAE(nn.Module):
    """Transformer encoder-decoder over one view's tokens, shared across views (raw JEPA units
    in and out; the standardisation is internal)."""

    def __init__(self, cfg: ISAEConfig):
        super().__init__()
        self.cfg = cfg
        self.enc_in = nn.Linear(cfg.d, cfg.width)
        self.encoder = _stack(cfg.width, cfg.heads, cfg.ffn, cfg.enc_layers, cfg.dropout)
        self.enc_out = nn.Linear(cfg.width, 2 * cfg.d_z)
        self.dec_in = nn.Linear(cfg.d_z, cfg.width)
        self.decoder = _stack(cfg.width, cfg.heads, cfg.ffn, cfg.dec_layers, cfg.dropout)
        self.dec_out = nn.Linear(cfg.width, cfg.d)
        self.register_buffer("token_mean", torch.zeros(cfg.d))
        self.register_buffer("token_std", torch.ones(cfg.d))
        self.sigreg = SIGReg(cfg.sigreg_config())
        self.beta = 0.0 if cfg.kl_warmup_frac > 0 else cfg.beta_max
        self._step = 0

    @torch.no_grad()
    def fit_token_stats(self, tokens: torch.Tensor) -> None:
        """Set ``token_mean`` / ``token_std`` ``(d,)`` from sample tokens ``(..., d)``."""
        x = self._check_tokens(tokens, "tokens", min_dim=2).reshape(-1, self.cfg.d).double()
        self.token_mean.copy_(x.mean(0).float())
        self.token_std.copy_(x.std(0).clamp_min(1e-6).float())

    def _check_tokens(self, F: torch.Tensor, name: str, min_dim: int = 3) -> torch.Tensor:
        check(isinstance(F, torch.Tensor), name, "a torch.Tensor", type(F).__name__)
        ok = F.dim() == 3 if min_dim == 3 else F.dim() >= 2
        check(
            ok and F.shape[-1] == self.cfg.d,
            f"{name}.shape",
            f"(b, n, d={self.cfg.d})" if min_dim == 3 else f"(..., d={self.cfg.d})",
            tuple(F.shape),
        )
        if not torch.isfinite(F).all():
            raise ConfigError(
                f"{name}: expected finite values, got {int((~torch.isfinite(F)).sum())} NaN/inf"
            )
        return F.float()

    def standardise(self, F: torch.Tensor) -> torch.Tensor:
        return (F - self.token_mean) / self.token_std

    def _encode_std(self, Fn: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.enc_in(Fn) + sinusoidal_positions(Fn.shape[1], self.cfg.width, Fn.device)
        mu, logvar = self.enc_out(self.encoder(h)).chunk(2, dim=-1)
        return mu, logvar.clamp(self.cfg.logvar_min, self.cfg.logvar_max)

    def _decode_std(self, z: torch.Tensor) -> torch.Tensor:
        h = self.dec_in(z) + sinusoidal_positions(z.shape[1], self.cfg.width, z.device)
        return self.dec_out(self.decoder(h))

    def encode(self, F: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``F`` ``(b, n, d)`` raw JEPA tokens -> ``mu, logvar`` ``(b, n, d_z)`` (the posterior)."""
        return self._encode_std(self.standardise(self._check_tokens(F, "F")))

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        """``z`` ``(b, n, d_z)`` -> reconstructed raw JEPA tokens ``(b, n, d)`` (the decoder)."""
        check(
            isinstance(z, torch.Tensor) and z.dim() == 3 and z.shape[-1] == self.cfg.d_z,
            "z.shape",
            f"(b, n, d_z={self.cfg.d_z})",
            tuple(z.shape) if isinstance(z, torch.Tensor) else type(z).__name__,
        )
        if not torch.isfinite(z).all():
            raise ConfigError("z: expected finite values, got NaN/inf")
        return self._decode_std(z.float()) * self.token_std + self.token_mean

    def forward(self, F: torch.Tensor) -> torch.Tensor:
        """Deterministic latent ``mu`` ``(b, n, d_z)``."""
        return self.encode(F)[0]

    def on_step_start(self, step: int, total_steps: int) -> None:
        """Engine hook: KL warm-up ``beta(step)`` and the SIGReg direction seed follow the step."""
        self._step = int(step)
        self.beta = beta_at(step, total_steps, self.cfg.beta_max, self.cfg.kl_warmup_frac)
        self.sigreg.set_step(step)

    def loss(self, batch) -> tuple[torch.Tensor, dict[str, float]]:
        """``batch``: tokens ``(b, n, d)`` or a dict with ``"tokens"`` -> (L_ISAE, metrics)."""
        F = batch["tokens"] if isinstance(batch, dict) else batch
        Fn = self.standardise(self._check_tokens(F, "batch.tokens"))
        mu, logvar = self._encode_std(Fn)
        std = torch.exp(0.5 * logvar)
        z = mu + std * torch.randn_like(std) if self.training else mu
        F_hat = self._decode_std(z)
        mse = (F_hat - Fn).pow(2).mean()  # L_rec, first term (mean over channels)
        cos_sim = nnf.cosine_similarity(F_hat, Fn, dim=-1, eps=1e-6).mean()
        rec = mse + self.cfg.lambda_cos * (1.0 - cos_sim)
        kl = (0.5 * (mu.pow(2) + logvar.exp() - 1.0 - logvar)).sum(-1).mean()  # L_KL
        iso_in = (z if self.cfg.sigreg_input == "z" else mu).reshape(-1, self.cfg.d_z)
        if self.cfg.lambda_iso > 0:
            iso = self.sigreg(iso_in, step=self._step)  # L_iso
        else:  # logged for the ablation curve, no gradient
            with torch.no_grad():
                iso = self.sigreg(iso_in.detach(), step=self._step)
        total = rec + self.beta * kl + self.cfg.lambda_iso * iso  # L_ISAE
        metrics = {
            "loss": float(total.detach()),
            "rec": float(rec.detach()),
            "mse": float(mse.detach()),
            "cos_sim": float(cos_sim.detach()),
            "one_minus_cos": float(1.0 - cos_sim.detach()),
            "kl": float(kl.detach()),
            "beta": float(self.beta),
            "beta_kl": float(self.beta * kl.detach()),
            "sigreg": float(iso.detach()),
            "lambda_iso_sigreg": float(self.cfg.lambda_iso * iso.detach()),
            "sigreg_floor": self.sigreg.floor(),
            "mu_std": float(mu.detach().std()),
            "sigma_mean": float(std.detach().mean()),
        }
        return total, metrics

    @torch.no_grad()
    def reconstruction_cosine(self, F: torch.Tensor) -> dict[str, float]:
        """Mean per-token cosine of ``decode(mu)`` vs ``F`` (standardised and raw units), no sampling."""
        mu, _ = self.encode(F)
        F_hat = self.decode(mu)
        Fn, Hn = self.standardise(F.float()), self.standardise(F_hat)
        return {
            "cos_std": float(nnf.cosine_similarity(Hn, Fn, dim=-1).mean()),
            "cos_raw": float(nnf.cosine_similarity(F_hat, F.float(), dim=-1).mean()),
            "mse_std": float((Hn - Fn).pow(2).mean()),
        }
