"""Observation -> ISAE latent, and instruction -> text tokens: the one code path shared by the
latent dataset (training) and the closed-loop policy (evaluation), so both see identical latents.

    frames (b, H, W, 3) uint8 --JEPA--> tokens (b, t', n, d) --ISAE mu--> z (b, t', h, w, d_z)

The ISAE standardises JEPA tokens itself (``token_mean`` / ``token_std`` buffers) and its
deterministic latent is the posterior mean ``mu`` (paper Sec. "Diffusion-Friendly Semantic
Autoencoding"; ``z = mu`` at Stage III, where the ISAE is frozen).
"""

from __future__ import annotations

import numpy as np
import torch

from leapbot_lite.config import check


@torch.no_grad()
def encode_frames(fx, isae, frames, batch: int = 64) -> torch.Tensor:
    """``frames (b, H, W, 3)`` uint8 of one view -> ISAE ``mu`` as ``(b, t', h, w, d_z)`` float32.

    Each frame is one observation, given to the JEPA as a clip of length 1 ``(b, 1, H, W, 3)``
    (the JEPA repeats it to one tubelet). This matches the data contract (a window holds the
    current frame of each view) and what the closed-loop policy has at every decision step.
    """
    frames = torch.as_tensor(np.asarray(frames))
    check(frames.ndim == 4 and frames.shape[-1] == 3, "frames", "(b, H, W, 3)", tuple(frames.shape))
    check(frames.dtype == torch.uint8, "frames dtype", "uint8", frames.dtype)
    t_, h, w = fx.grid_for(1) if hasattr(fx, "grid_for") else fx.grid
    out = []
    for i in range(0, len(frames), batch):
        chunk = frames[i:i + batch]
        tokens = torch.as_tensor(fx.encode(chunk[:, None]))  # (b, t', n, d)
        b = tokens.shape[0]
        check(tuple(tokens.shape[1:3]) == (t_, h * w), "JEPA tokens", f"(b, {t_}, {h * w}, d)",
              tuple(tokens.shape))
        mu, _ = isae.encode(tokens.reshape(b, t_ * h * w, tokens.shape[-1]).float())
        out.append(mu.reshape(b, t_, h, w, mu.shape[-1]).float())
    return torch.cat(out)


@torch.no_grad()
def encode_observation(fx, isae, obs: dict, views=("third", "wrist")) -> torch.Tensor:
    """One observation dict (``obs[view]`` ``(H, W, 3)`` uint8) -> ``z_obs (1, v, t', h, w, d_z)``."""
    z = [encode_frames(fx, isae, np.asarray(obs[v])[None]) for v in views]  # each (1, t', h, w, d_z)
    return torch.stack(z, 1)


@torch.no_grad()
def embed_instructions(text_encoder, instructions: list[str]) -> tuple[torch.Tensor, torch.Tensor]:
    """Instruction strings -> ``text (u, n_text, text_dim)`` float32, ``text_mask (u, n_text)`` bool."""
    check(len(instructions) >= 1, "instructions", "at least one string", instructions)
    out = text_encoder(list(instructions))  # mot.text encoders: dict(text, text_mask)
    text, mask = out["text"], out["text_mask"]
    text, mask = torch.as_tensor(text).float(), torch.as_tensor(mask).bool()
    check(text.ndim == 3 and text.shape[0] == len(instructions), "text embedding",
          f"({len(instructions)}, n_text, text_dim)", tuple(text.shape))
    return text, mask
