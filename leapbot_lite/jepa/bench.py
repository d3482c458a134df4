"""``leapbot bench jepa``: feature-extraction throughput, batched vs one clip at a time.

Both run :meth:`FeatureExtractor.encode` on the same randomly initialised encoder (the scale's
``JEPAConfig``) and the same frames; the result is ``frames/s`` for each and their ``ratio``.
"""

from __future__ import annotations

import torch

from leapbot_lite.bench import timed_loop
from leapbot_lite.config import ConfigError, get_scale, seed_everything
from leapbot_lite.jepa.features import FeatureExtractor
from leapbot_lite.jepa.vit import Encoder, JEPAConfig, count_params


def bench_features(args) -> dict:
    """frames/s of ``encode`` with a batch of clips vs a loop over single clips, and the ratio."""
    scale = get_scale(getattr(args, "scale", None))
    seconds = float(getattr(args, "seconds", None) or 2.0)
    batch = int(getattr(args, "batch", None) or 64)
    device = "cuda" if torch.cuda.is_available() else "cpu"
    if scale == "paper" and device == "cpu":
        raise ConfigError("scale: expected toy or small on CPU (the paper's ViT-G is "
                          "meta-device only here), got 'paper'")
    seed_everything(0)
    cfg = JEPAConfig.preset(scale)
    fx = FeatureExtractor(Encoder(cfg), device=device, batch_size=batch)
    g = torch.Generator().manual_seed(0)
    s, t = cfg.image_size, cfg.frames_per_clip
    frames = torch.randint(0, 256, (batch, t, s, s, 3), dtype=torch.uint8, generator=g)

    def batched(_):
        fx.encode(frames, batch_size=batch)

    def single(_):
        for i in range(batch):
            fx.encode(frames[i:i + 1], batch_size=1)

    calls_b, wall_b, _ = timed_loop(batched, seconds)
    calls_1, wall_1, _ = timed_loop(single, seconds)
    fps_b, fps_1 = calls_b * batch * t / wall_b, calls_1 * batch * t / wall_1
    return {"scale": scale, "device": device, "threads": torch.get_num_threads(),
            "encoder_params": count_params(fx.encoder), "clip_frames": t, "batch": batch,
            "tokens_per_clip": cfg.grid[0] * cfg.grid[1] * cfg.grid[2],
            "frames_per_s_batched": round(fps_b, 1), "frames_per_s_single": round(fps_1, 1),
            "ratio": round(fps_b / fps_1, 2), "calls": {"batched": calls_b, "single": calls_1},
            "seconds_each": seconds}
