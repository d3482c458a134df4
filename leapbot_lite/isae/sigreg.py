"""SIGReg: the sliced Epps-Pulley test of ``z ~ N(0, I)`` (paper Sec. "Diffusion-Friendly
Semantic Autoencoding", ``L_iso = R_SIGReg(z)``; LeJEPA's sliced isotropic Gaussian regulariser).

Algorithm (one call, samples ``z`` of shape ``(n, d_z)``):

1. draw ``M`` random unit directions ``A`` of shape ``(d_z, M)`` from a ``torch.Generator`` seeded
   with ``(seed, step)`` only - never from the global RNG - so every data-parallel rank draws the
   *same* directions at the same step, and a resumed run redraws the same ones;
2. optionally subsample ``max_rows`` rows (same generator, so the same rows on every rank);
3. project, ``h = z A`` ``(n, M)``;
4. on ``K = 17`` knots ``t_k`` in ``[0, t_max = 3]`` compare the empirical characteristic function
   of each projection with the standard normal one ``exp(-t^2/2)``::

       err_k = (mean_n cos(t_k h_n) - exp(-t_k^2/2))^2 + (mean_n sin(t_k h_n))^2

5. integrate with trapezoid weights doubled for ``t < 0`` (the error is even in ``t``) times the
   Gaussian window ``exp(-t^2/2)``, multiply by ``n`` and average over the ``M`` slices::

       T = n * sum_k w_k exp(-t_k^2/2) err_k      (mean over slices)

**The floor is not zero.** For truly Gaussian samples ``E[n err_k] = 1 - exp(-t_k^2)`` exactly (the
variance of an empirical characteristic function), so the statistic sits at
``gaussian_floor() = sum_k w_k exp(-t_k^2/2) (1 - exp(-t_k^2)) ~= 1.05`` for *every* ``n``
(17 knots on [0, 3]). Deviations from N(0, I) grow *linearly* with ``n``, so ``lambda_iso``
effectively scales with the number of rows, which are therefore capped (``max_rows``).

Numerics: directions are built in float32 with a clamped norm (a zero column must never produce
NaN), and the statistic is evaluated in float32 even under autocast.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from leapbot_lite.config import ConfigError, check

_SEED_MIX = 0x9E3779B97F4A7C15  # golden-ratio constant: decorrelates (seed, step) pairs


def step_generator(seed: int, step: int) -> torch.Generator:
    """A CPU generator seeded from ``(seed, step)`` only (shared by all data-parallel ranks)."""
    check(isinstance(seed, int) and seed >= 0, "sigreg.seed", "a non-negative int", seed)
    check(isinstance(step, int) and step >= 0, "sigreg.step", "a non-negative int", step)
    g = torch.Generator(device="cpu")
    g.manual_seed((seed * _SEED_MIX + step * 1_000_003 + 12345) % (2**63 - 1))
    return g


def random_directions(d: int, num_slices: int, generator: torch.Generator) -> torch.Tensor:
    """``num_slices`` unit vectors in R^d as the columns of a float32 ``(d, M)`` matrix."""
    check(d >= 1, "d", ">= 1", d)
    check(num_slices >= 1, "num_slices", ">= 1", num_slices)
    a = torch.randn(d, num_slices, generator=generator, dtype=torch.float32)
    return a / a.norm(dim=0, keepdim=True).clamp_min(1e-12)


def quadrature(knots: int = 17, t_max: float = 3.0) -> tuple[torch.Tensor, torch.Tensor]:
    """Knots ``t`` ``(K,)`` and weights ``w_k * exp(-t_k^2/2)`` ``(K,)`` (trapezoid on [-t_max, t_max]
    folded onto [0, t_max]: interior weight ``2 dt``, end weights ``dt``)."""
    check(knots >= 2, "knots", ">= 2", knots)
    check(t_max > 0, "t_max", "> 0", t_max)
    t = torch.linspace(0.0, t_max, knots, dtype=torch.float32)
    dt = t_max / (knots - 1)
    w = torch.full((knots,), 2.0 * dt)
    w[[0, -1]] = dt
    return t, w * torch.exp(-0.5 * t**2)


def gaussian_floor(knots: int = 17, t_max: float = 3.0) -> float:
    """Expected value of :func:`epps_pulley` (with the ``n`` factor) for N(0, 1) samples, any n."""
    t, w = quadrature(knots, t_max)
    return float((w * (1.0 - torch.exp(-(t**2)))).sum())


def epps_pulley(
    h: torch.Tensor, knots: int = 17, t_max: float = 3.0, scale_by_n: bool = True
) -> torch.Tensor:
    """Epps-Pulley statistic of each column of ``h`` ``(n, M)`` against N(0, 1) -> ``(M,)``.

    ``scale_by_n=True`` multiplies by ``n`` (floor ~1.05, see module docstring); ``False`` gives
    the raw weighted characteristic-function distance (floor ~1.05 / n).
    """
    check(h.dim() == 2, "h", "a 2-D (n, M) tensor", tuple(h.shape))
    check(h.shape[0] >= 2, "h.shape[0] (samples)", ">= 2", h.shape[0])
    t, w = quadrature(knots, t_max)
    t, w = t.to(h.device), w.to(h.device)
    with torch.autocast(device_type=h.device.type, enabled=False):
        x = h.float().unsqueeze(-1) * t  # (n, M, K)
        cos_mean = torch.cos(x).mean(0)  # (M, K)
        sin_mean = torch.sin(x).mean(0)
        err = (cos_mean - torch.exp(-0.5 * t**2)) ** 2 + sin_mean**2
        stat = err @ w  # (M,)
    return stat * h.shape[0] if scale_by_n else stat


def _check_samples(z: torch.Tensor, name: str) -> torch.Tensor:
    check(isinstance(z, torch.Tensor), name, "a torch.Tensor", type(z).__name__)
    check(z.dim() >= 2, f"{name}.shape", "(..., n, d) with at least 2 dims", tuple(z.shape))
    z = z.reshape(-1, z.shape[-1])
    check(z.shape[0] >= 2, f"{name} rows", ">= 2 samples", z.shape[0])
    if not torch.isfinite(z.detach()).all():
        raise ConfigError(
            f"{name}: expected finite values, got {int((~torch.isfinite(z.detach())).sum())} "
            "NaN/inf entries"
        )
    return z


@dataclass
class SIGRegConfig:
    """Hyper-parameters of the regulariser (paper: M = 1024 slices; LeJEPA: 17 knots on [0, 3])."""

    num_slices: int = 1024
    knots: int = 17
    t_max: float = 3.0
    max_rows: int = 2048  # cap on the rows (tokens) used per call: cost O(rows * M * K)
    seed: int = 0

    def __post_init__(self):
        check(self.num_slices >= 1, "num_slices", ">= 1", self.num_slices)
        check(self.knots >= 2, "knots", ">= 2", self.knots)
        check(self.t_max > 0, "t_max", "> 0", self.t_max)
        check(self.max_rows >= 2, "max_rows", ">= 2", self.max_rows)
        check(self.seed >= 0, "seed", ">= 0", self.seed)


class SIGReg(torch.nn.Module):
    """``R_SIGReg(z)``: mean sliced Epps-Pulley statistic of the rows of ``z`` ``(..., n, d_z)``.

    Directions and row subsample depend only on ``(cfg.seed, step)``; without ``step`` the
    module's own counter (:meth:`set_step`) is used and incremented.
    """

    def __init__(self, cfg: SIGRegConfig | None = None):
        super().__init__()
        self.cfg = cfg or SIGRegConfig()
        self.step = 0

    def set_step(self, step: int) -> None:
        self.step = int(step)

    def forward(self, z: torch.Tensor, step: int | None = None) -> torch.Tensor:
        z = _check_samples(z, "z")
        use_step = self.step if step is None else int(step)
        g = step_generator(self.cfg.seed, use_step)
        a = random_directions(z.shape[1], self.cfg.num_slices, g).to(z.device)
        if z.shape[0] > self.cfg.max_rows:
            rows = torch.randperm(z.shape[0], generator=g)[: self.cfg.max_rows].to(z.device)
            z = z[rows]
        stat = epps_pulley(z.float() @ a, self.cfg.knots, self.cfg.t_max).mean()
        if step is None:
            self.step += 1
        return stat

    def floor(self) -> float:
        """Expected value for N(0, I) samples (~1.05): read the training curve against this."""
        return gaussian_floor(self.cfg.knots, self.cfg.t_max)


def sliced_epps_pulley(
    z: torch.Tensor, num_slices: int = 1024, seed: int = 0, knots: int = 17, t_max: float = 3.0
) -> torch.Tensor:
    """Per-slice statistics ``(M,)`` of ``z`` ``(n, d)`` on fresh directions from ``seed`` (no cap)."""
    z = _check_samples(z, "z")
    a = random_directions(z.shape[1], num_slices, step_generator(seed, 0)).to(z.device)
    return epps_pulley(z.float() @ a, knots, t_max)
