"""Figures of notebook ``02_isae_isotropy``: loss curves, spectra, Q-Q plots, projection histograms.

Every function takes plain data (metric histories, isotropy reports, latent rows ``(n, d_z)``)
and returns a matplotlib ``Figure``; nothing here trains or loads models.
"""

from __future__ import annotations

import math
from pathlib import Path

import torch

from leapbot_lite.isae.isotropy import directions, normal_quantiles
from leapbot_lite.isae.sigreg import gaussian_floor

# (metric key, title, log-scale y)
LOSS_TERMS = (
    ("loss", "L_ISAE (total)", True),
    ("mse", "MSE (L_rec)", True),
    ("one_minus_cos", "1 - cos (L_rec)", True),
    ("kl", "KL (L_KL)", False),
    ("beta", "beta(step): linear warm-up", False),
    ("sigreg", "SIGReg (L_iso), floor ~1.05", True),
)


def read_history(artifact_dir) -> list[dict]:
    """The ``metrics.jsonl`` lines of a training artifact."""
    from leapbot_lite.engine.trainer import read_metrics

    return read_metrics(Path(artifact_dir) / "metrics.jsonl")


def plot_loss_curves(histories: dict[str, list[dict]]):
    """One panel per loss term, one line per run (e.g. KL only vs KL + SIGReg)."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(13, 6.5))
    for ax, (key, title, log) in zip(axes.flat, LOSS_TERMS):
        for name, hist in histories.items():
            rows = [h for h in hist if key in h]
            ax.plot([h["step"] for h in rows], [h[key] for h in rows], label=name)
        if key == "sigreg":
            ax.axhline(gaussian_floor(), color="k", ls="--", lw=1, label="N(0, I) floor")
        if log:
            ax.set_yscale("log")
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("step")
    axes.flat[-1].legend(fontsize=8)
    fig.tight_layout()
    return fig


def plot_spectra(reports: dict[str, dict], ax=None):
    """Covariance eigenvalues (descending, normalised to mean 1) of each latent set."""
    import matplotlib.pyplot as plt

    if ax is None:
        _, ax = plt.subplots(figsize=(6.5, 4))
    fig = ax.figure
    for name, rep in reports.items():
        eig = torch.tensor(rep["eigenvalues"])
        eig = eig / eig.mean().clamp_min(1e-12)
        ax.semilogy(
            range(1, len(eig) + 1),
            eig.clamp_min(1e-8),
            marker="o",
            ms=3,
            label=f"{name} (eff. rank {rep['effective_rank']:.1f}/{rep['d']})",
        )
    ax.axhline(1.0, color="k", ls="--", lw=1, label="isotropic")
    ax.set_xlabel("eigenvalue index")
    ax.set_ylabel("eigenvalue / mean")
    ax.set_title("Covariance eigen-spectrum")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def _projection(x: torch.Tensor, direction: int, num_directions: int, seed: int) -> torch.Tensor:
    a = directions(x.shape[1], num_directions, seed)
    return (x.double() @ a[:, direction % num_directions]).sort().values


def plot_qq(
    sets: dict[str, torch.Tensor],
    direction: int = 0,
    num_directions: int = 64,
    seed: int = 0,
    max_rows: int = 4000,
):
    """Q-Q plot of each set's projection on fresh direction ``direction`` against N(0, 1)."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(sets), figsize=(4 * len(sets), 3.6), squeeze=False)
    for ax, (name, x) in zip(axes[0], sets.items()):
        x = x[:: max(1, len(x) // max_rows)]
        h = _projection(x, direction, num_directions, seed)
        q = normal_quantiles(len(h))
        ax.plot(q, h, ".", ms=2)
        lim = float(max(q.abs().max(), h.abs().max()))
        ax.plot([-lim, lim], [-lim, lim], "k--", lw=1)
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("N(0, 1) quantile")
    axes[0][0].set_ylabel(f"projection on direction {direction}")
    fig.tight_layout()
    return fig


def plot_projection_hist(
    sets: dict[str, torch.Tensor],
    direction: int = 0,
    num_directions: int = 64,
    seed: int = 0,
    bins: int = 60,
    axes=None,
):
    """Histogram of each set's projection on one fresh direction, with the N(0, 1) density.

    ``axes``: optional sequence of ``len(sets)`` matplotlib axes to draw into."""
    import matplotlib.pyplot as plt

    if axes is None:
        axes = plt.subplots(1, len(sets), figsize=(4 * len(sets), 3.4), squeeze=False)[1][0]
    fig = axes[0].figure
    grid = torch.linspace(-4, 4, 200)
    dens = torch.exp(-0.5 * grid**2) / math.sqrt(2 * math.pi)
    for ax, (name, x) in zip(axes, sets.items()):
        h = _projection(x, direction, num_directions, seed)
        ax.hist(h.numpy(), bins=bins, range=(-5, 5), density=True, alpha=0.6)
        ax.plot(grid, dens, "k", lw=1.2, label="N(0, 1)")
        ax.set_title(f"{name}\nmean {float(h.mean()):.2f}, std {float(h.std()):.2f}", fontsize=9)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"projection on direction {direction}", fontsize=10)
    fig.tight_layout()
    return fig
