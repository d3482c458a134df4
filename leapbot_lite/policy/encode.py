"""Observation -> ISAE latent, and instruction -> text tokens: the one code path shared by the
latent dataset (training) and the closed-loop policy (evaluation).

    clips (b, c, H, W, 3) uint8 --JEPA--> tokens (b, t', n, d) --ISAE mu--> z (b, t', h, w, d_z)

The observation at step t is the clip of the ``c`` frames ending at t (``OBS_CLIPS``):
``"history"``, consecutive frames as the ISAE saw at Stage II; ``"repeat"``, the frame at t
alone. Frames before an episode's start repeat its first. ``z = mu`` at Stage III (paper Sec.
"Diffusion-Friendly Semantic Autoencoding").
"""

from __future__ import annotations

import numpy as np
import torch

from leapbot_lite.config import check

OBS_CLIPS = ("history", "repeat")


def clip_frames(fx, obs_clip: str) -> int:
    """Frames ``c`` per observation clip: the ISAE's clip length (``"history"``) or 1."""
    from leapbot_lite.isae.stages import clip_length

    check(obs_clip in OBS_CLIPS, "obs_clip", f"one of {OBS_CLIPS}", obs_clip)
    return 1 if obs_clip == "repeat" else clip_length(fx)


def history_clips(video, c: int) -> np.ndarray:
    """``video (T, H, W, 3)`` -> ``(T, c, H, W, 3)``: row t holds frames ``t-c+1 .. t`` (indices
    below 0 give frame 0)."""
    video = np.asarray(video)
    idx = np.clip(np.arange(len(video))[:, None] + np.arange(1 - c, 1)[None], 0, None)
    return video[idx]


@torch.no_grad()
def encode_clips(fx, isae, clips, batch: int = 64) -> torch.Tensor:
    """``clips (b, c, H, W, 3)`` uint8 of one view -> ISAE ``mu`` ``(b, t', h, w, d_z)``."""
    clips = torch.as_tensor(np.asarray(clips))
    check(clips.ndim == 5 and clips.shape[-1] == 3, "clips", "(b, c, H, W, 3)", tuple(clips.shape))
    check(clips.dtype == torch.uint8, "clips dtype", "uint8", clips.dtype)
    t_, h, w = fx.grid_for(clips.shape[1]) if hasattr(fx, "grid_for") else fx.grid
    out = []
    for i in range(0, len(clips), batch):
        tokens = torch.as_tensor(fx.encode(clips[i:i + batch]))  # (b, t', n, d)
        b = tokens.shape[0]
        check(tuple(tokens.shape[1:3]) == (t_, h * w), "JEPA tokens", f"(b, {t_}, {h * w}, d)",
              tuple(tokens.shape))
        mu, _ = isae.encode(tokens.reshape(b, t_ * h * w, tokens.shape[-1]).float())
        out.append(mu.reshape(b, t_, h, w, mu.shape[-1]).float())
    return torch.cat(out)


@torch.no_grad()
def encode_frames(fx, isae, video, batch: int = 64, obs_clip: str = "history") -> torch.Tensor:
    """Every step's observation clip of one view's ``video (T, H, W, 3)`` uint8 -> ISAE ``mu``
    ``(T, t', h, w, d_z)``."""
    video = np.asarray(video)
    check(video.ndim == 4 and video.shape[-1] == 3, "frames", "(T, H, W, 3)", video.shape)
    return encode_clips(fx, isae, history_clips(video, clip_frames(fx, obs_clip)), batch)


@torch.no_grad()
def encode_observation(fx, isae, obs: dict, views=("third", "wrist"), previous=(),
                       obs_clip: str = "history") -> torch.Tensor:
    """One observation dict (``obs[view]`` ``(H, W, 3)`` uint8) -> ``z_obs (1, v, t', h, w,
    d_z)``; ``previous``: the episode's earlier observations, oldest first."""
    c = clip_frames(fx, obs_clip)
    seq = [*previous, obs][-c:]
    z = [encode_clips(fx, isae, history_clips([np.asarray(o[v]) for o in seq], c)[-1:])
         for v in views]
    return torch.stack(z, 1)  # each (1, t', h, w, d_z)


@torch.no_grad()
def embed_instructions(text_encoder, instructions: list[str]) -> tuple[torch.Tensor, torch.Tensor]:
    """Instruction strings -> ``text (u, n_text, text_dim)`` float32, ``text_mask (u, n_text)`` bool."""
    check(len(instructions) >= 1, "instructions", "at least one string", instructions)
    out = text_encoder(list(instructions))  # mot.text encoders: dict(text, text_mask)
    text, mask = torch.as_tensor(out["text"]).float(), torch.as_tensor(out["text_mask"]).bool()
    check(text.ndim == 3 and text.shape[0] == len(instructions), "text embedding",
          f"({len(instructions)}, n_text, text_dim)", tuple(text.shape))
    return text, mask
