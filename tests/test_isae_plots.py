"""Notebook 02 figures build from plain data (histories, reports, latent rows)."""

import matplotlib

matplotlib.use("Agg")

import torch

from leapbot_lite.isae import plots
from leapbot_lite.isae.isotropy import isotropy_report


def test_figures_build():
    g = torch.Generator().manual_seed(0)
    sets = {
        "gauss": torch.randn(500, 4, generator=g),
        "aniso": torch.randn(500, 4, generator=g) * 3,
    }
    hist = [
        {
            "step": s,
            "loss": 2.0 / s,
            "mse": 1.0 / s,
            "one_minus_cos": 0.5 / s,
            "kl": 1.0,
            "beta": s / 10,
            "sigreg": 10.0 / s,
        }
        for s in range(1, 11)
    ]
    fig = plots.plot_loss_curves({"a": hist, "b": hist})
    assert len(fig.axes) == 6 and len(fig.axes[5].lines) == 3  # two runs + the floor line
    fig = plots.plot_spectra({k: isotropy_report(v, num_directions=16) for k, v in sets.items()})
    assert len(fig.axes[0].lines) == 3
    fig = plots.plot_qq(sets, direction=2, num_directions=8)
    assert len(fig.axes) == 2
    fig = plots.plot_projection_hist(sets, direction=1, num_directions=8)
    assert len(fig.axes) == 2 and "std" in fig.axes[1].get_title()
    matplotlib.pyplot.close("all")
