"""Synthetic MoT inputs (tests, notebook 03, benchmark): Gaussian latents, proprio and actions,
the offline text encoder's instructions."""

from __future__ import annotations

import torch

from leapbot_lite.mot.config import MoTConfig
from leapbot_lite.mot.text import OfflineTextEncoder

INSTRUCTIONS = ("pick up the red cube and place it in the bowl", "push the blue block left",
                "open the drawer", "stack the green cube on the red cube")


def synthetic_inputs(cfg: MoTConfig, batch: int = 2, seed: int = 0) -> dict:
    """dict(z_obs, z_fut (b, V, t, h, w, d_z), actions (b, H, A), action_mask (b, H) bool,
    context dict(text, text_mask, proprio)), all from one seeded generator."""
    g = torch.Generator().manual_seed(seed)
    shape = (batch, cfg.n_views, *cfg.grid, cfg.d_z)
    text = [INSTRUCTIONS[i % len(INSTRUCTIONS)] for i in range(batch)]
    context = OfflineTextEncoder(cfg.text_dim, cfg.text_len)(text)
    context["proprio"] = torch.randn(batch, cfg.proprio_dim, generator=g)
    return {
        "z_obs": torch.randn(shape, generator=g),
        "z_fut": torch.randn(shape, generator=g),
        "actions": torch.randn(batch, cfg.horizon, cfg.action_dim, generator=g),
        "action_mask": torch.ones(batch, cfg.horizon, dtype=torch.bool),
        "context": context,
    }
