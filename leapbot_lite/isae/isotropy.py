"""Isotropy diagnostics for any sample set ``x`` ``(n, d)``: how close is it to N(0, I)?

The numbers behind the ISAE ablation (paper Table 4 ``tab:main_ablation``): covariance spectrum,
effective rank (Roy & Vetterli 2007) and condition number; per-dimension mean and std; the
sliced Epps-Pulley statistic (:mod:`~leapbot_lite.isae.sigreg`), skewness, excess kurtosis and
sliced Wasserstein-2 of fresh 1-D projections, each next to a same-size N(0, I) reference.
"""

from __future__ import annotations

import torch

from leapbot_lite.config import check
from leapbot_lite.isae.sigreg import (
    _check_samples,
    epps_pulley,
    gaussian_floor,
    random_directions,
    step_generator,
)


def _samples(x) -> torch.Tensor:
    x = torch.as_tensor(x)
    check(x.dim() == 2, "x.shape", "(n, d)", tuple(x.shape))
    return _check_samples(x.double(), "x")


def spectrum(x) -> torch.Tensor:
    """Eigenvalues ``(d,)`` of the sample covariance, descending."""
    x = _samples(x)
    c = torch.cov(x.T).reshape(x.shape[1], x.shape[1])
    return torch.linalg.eigvalsh(c).flip(0).clamp_min(0.0)


def effective_rank(eig: torch.Tensor) -> float:
    """``exp`` of the entropy of the normalised eigenvalues (``d`` = isotropic, 1 = rank one)."""
    p = eig.double().clamp_min(0) / eig.double().clamp_min(0).sum().clamp_min(1e-300)
    p = p[p > 0]
    return float(torch.exp(-(p * p.log()).sum()))


def condition_number(eig: torch.Tensor, eps: float = 1e-12) -> float:
    """``lambda_max / lambda_min`` (min clamped at ``eps * lambda_max``)."""
    eig = eig.double()
    return float(eig.max() / eig.min().clamp_min(eps * float(eig.max())))


def directions(d: int, num: int, seed: int) -> torch.Tensor:
    """Fresh unit directions ``(d, num)`` for diagnostics (independent of any training step)."""
    return random_directions(d, num, step_generator(seed, 10**9 + 7)).double()


def projection_moments(h: torch.Tensor) -> dict[str, torch.Tensor]:
    """Skewness and excess kurtosis ``(M,)`` of each column of ``h`` ``(n, M)``."""
    c = h - h.mean(0)
    s = c.pow(2).mean(0).clamp_min(1e-300).sqrt()
    return {"skew": (c.pow(3).mean(0) / s**3), "excess_kurtosis": (c.pow(4).mean(0) / s**4 - 3.0)}


def normal_quantiles(n: int, dtype=torch.float64) -> torch.Tensor:
    """``Phi^-1((i - 1/2) / n)`` for ``i = 1..n``."""
    p = (torch.arange(1, n + 1, dtype=dtype) - 0.5) / n
    return torch.special.ndtri(p)


def sliced_wasserstein(x, num_directions: int = 256, seed: int = 0) -> float:
    """Sliced W2 distance of the samples to N(0, I) (sorted projections vs normal quantiles)."""
    x = _samples(x)
    h = (x @ directions(x.shape[1], num_directions, seed)).sort(dim=0).values  # (n, M)
    q = normal_quantiles(x.shape[0])[:, None]
    return float((h - q).pow(2).mean().sqrt())


def isotropy_report(
    x, num_directions: int = 256, seed: int = 0, max_rows: int | None = 8192
) -> dict:
    """All diagnostics of ``x`` ``(n, d)`` in one JSON-able dict (lists for the spectrum and stds).

    ``max_rows`` caps the rows (a seeded subsample) so the Epps-Pulley numbers of different
    sample sets are comparable (the statistic scales with ``n``).
    """
    x = _samples(x)
    if max_rows is not None and x.shape[0] > max_rows:
        idx = torch.randperm(x.shape[0], generator=torch.Generator().manual_seed(seed))[:max_rows]
        x = x[idx]
    n, d = x.shape
    eig = spectrum(x)
    a = directions(d, num_directions, seed)
    h = x @ a
    mom = projection_moments(h)
    # the same directions on a same-size N(0, I) sample: the Epps-Pulley reference
    ep_ref = torch.randn(n, d, generator=torch.Generator().manual_seed(seed + 99991),
                         dtype=torch.float64)
    # shape only: the same test after dividing by the overall RMS ("wrong scale" vs "wrong shape")
    rms = x.pow(2).mean().sqrt().clamp_min(1e-12)
    g = torch.Generator().manual_seed(seed + 7)
    ref = torch.randn(n, d, generator=g, dtype=torch.float64)
    return {
        "n": n,
        "d": d,
        "eigenvalues": eig.tolist(),
        "effective_rank": effective_rank(eig),
        "effective_rank_frac": effective_rank(eig) / d,
        "condition_number": condition_number(eig),
        "mean": x.mean(0).tolist(),
        "std": x.std(0).tolist(),
        "mean_abs_mean": float(x.mean(0).abs().mean()),
        "mean_std": float(x.std(0).mean()),
        "epps_pulley": float(epps_pulley(h.float()).mean()),
        "epps_pulley_gaussian_ref": float(epps_pulley((ep_ref @ a).float()).mean()),
        "epps_pulley_floor": gaussian_floor(),
        "epps_pulley_rescaled": float(epps_pulley((h / rms).float()).mean()),
        "skew_mean_abs": float(mom["skew"].abs().mean()),
        "excess_kurtosis_mean": float(mom["excess_kurtosis"].mean()),
        "excess_kurtosis_mean_abs": float(mom["excess_kurtosis"].abs().mean()),
        "sliced_wasserstein": sliced_wasserstein(x, num_directions, seed),
        "sliced_wasserstein_gaussian_ref": sliced_wasserstein(ref, num_directions, seed),
        "gaussian_ref_effective_rank": effective_rank(spectrum(ref)),
        "gaussian_ref_condition_number": condition_number(spectrum(ref)),
    }


SUMMARY_KEYS = (
    "effective_rank",
    "condition_number",
    "epps_pulley",
    "epps_pulley_rescaled",
    "sliced_wasserstein",
    "skew_mean_abs",
    "excess_kurtosis_mean_abs",
    "mean_abs_mean",
    "mean_std",
)


def summary(report: dict) -> dict[str, float]:
    """The scalar entries of :func:`isotropy_report` (drops the per-dimension lists)."""
    return {k: report[k] for k in SUMMARY_KEYS}
