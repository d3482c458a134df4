"""Frozen JEPA features: ``load_feature_extractor(artifact_dir).encode(frames) -> tokens``.

The paper's "frozen V-JEPA encoder" (appendix, ``F^(v) in R^{T x 576 x 1664}`` per camera
view; here ``(T', h*w, d)``). The stages ``jepa`` and ``jepa-lora`` both write
``encoder.safetensors`` (the EMA target encoder, LoRA merged) and ``encoder.json`` (its
:class:`JEPAConfig`).
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from leapbot_lite.config import ConfigError, check
from leapbot_lite.io import atomic_path, atomic_write_json
from leapbot_lite.jepa.model import preprocess
from leapbot_lite.jepa.vit import Encoder, JEPAConfig

ENCODER_FILE = "encoder.safetensors"
ENCODER_CONFIG = "encoder.json"


def save_encoder(encoder: Encoder, out_dir: Path, extra: dict | None = None) -> Path:
    """Write a (merged) encoder's weights + config into an artifact directory (atomic)."""
    from safetensors.torch import save_file

    out_dir = Path(out_dir)
    tensors = {k: v.detach().cpu().contiguous() for k, v in encoder.state_dict().items()}
    with atomic_path(out_dir / ENCODER_FILE) as tmp:
        save_file(tensors, str(tmp))
    atomic_write_json(out_dir / ENCODER_CONFIG, {"jepa": asdict(encoder.cfg), **(extra or {})})
    return out_dir / ENCODER_FILE


class FeatureExtractor:
    """Frames -> JEPA tokens, batched and without gradients (``t' = t / tubelet``, a single
    frame is repeated to one tubelet; ``n = h * w`` patches in row-major order)."""

    def __init__(self, encoder: Encoder, device: str | torch.device = "cpu", batch_size: int = 64,
                 info: dict | None = None):
        self.encoder = encoder.eval().requires_grad_(False).to(device)
        self.cfg: JEPAConfig = encoder.cfg
        self.config = self.cfg
        self.device = torch.device(device)
        self.batch_size = batch_size
        self.info = dict(info or {})

    @property
    def dim(self) -> int:
        return self.cfg.dim

    @property
    def grid(self) -> tuple[int, int, int]:
        """Token grid ``(t', h, w)`` of one clip of ``frames_per_clip`` frames."""
        return self.cfg.grid

    def grid_for(self, t: int) -> tuple[int, int, int]:
        g = self.cfg.image_size // self.cfg.patch_size
        return (max(t, self.cfg.tubelet) // self.cfg.tubelet, g, g)

    @torch.inference_mode()
    def encode(self, frames, batch_size: int | None = None) -> torch.Tensor:
        """frames uint8 (b, t, H, W, 3) (tensor or array) -> float32 (b, t', n, d) on CPU."""
        x = frames if isinstance(frames, torch.Tensor) else torch.from_numpy(np.asarray(frames))
        check(x.ndim == 5, "frames.shape", "(B, T, H, W, 3) uint8", tuple(x.shape))
        bs = batch_size or self.batch_size
        outs = []
        for i in range(0, x.shape[0], bs):
            xi = preprocess(x[i:i + bs].to(self.device), self.cfg)
            z = self.encoder(xi)  # (b, t'*n, d)
            outs.append(z.float().cpu())
        if not outs:
            raise ConfigError("frames: expected at least one clip (B >= 1), got B = 0")
        z = torch.cat(outs)
        t, h, w = self.grid_for(x.shape[1])
        return z.view(x.shape[0], t, h * w, self.cfg.dim)


def load_encoder(artifact_dir: str | Path) -> tuple[Encoder, dict]:
    """The merged encoder of a ``jepa`` / ``jepa-lora`` artifact and its ``encoder.json``."""
    from safetensors.torch import load_file

    from leapbot_lite.engine.checkpoint import verify_recorded_digest

    d = Path(artifact_dir)
    cpath, wpath = d / ENCODER_CONFIG, d / ENCODER_FILE
    if not cpath.exists() or not wpath.exists():
        raise ConfigError(f"artifact_dir: expected {ENCODER_CONFIG} and {ENCODER_FILE} in {d} "
                          "(an artifact of stage 'jepa' or 'jepa-lora'), got "
                          f"{sorted(p.name for p in d.iterdir()) if d.is_dir() else 'no directory'}")
    info = json.loads(cpath.read_text())
    enc = Encoder(JEPAConfig(**info["jepa"]))
    verify_recorded_digest(wpath)  # the sha256 the stage's done.json records, if any
    state = load_file(str(wpath))
    missing, unexpected = enc.load_state_dict(state, strict=False)
    if missing or unexpected:
        raise ConfigError(f"{wpath}: expected the keys of a JEPAConfig encoder, missing={missing}, "
                          f"unexpected={unexpected}")
    return enc, info


def load_feature_extractor(artifact_dir: str | Path, device: str | torch.device = "cpu",
                           batch_size: int = 64) -> FeatureExtractor:
    """Feature extractor of a ``jepa`` (base) or ``jepa-lora`` (LoRA merged) artifact."""
    enc, info = load_encoder(artifact_dir)
    return FeatureExtractor(enc, device=device, batch_size=batch_size, info=info)
