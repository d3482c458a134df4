"""The real predictive anchor: transformers' ``VJEPA2Model`` behind the feature-extractor API.

Optional extra ``vjepa2`` (``pip install "leapbot-lite[vjepa2]"``, i.e. ``transformers``).
:class:`VJEPA2FeatureExtractor` has the interface of :class:`~leapbot_lite.jepa.features.
FeatureExtractor`: ``encode(frames uint8 (b, t, H, W, 3)) -> float32 (b, t', n, d)``, ``grid``,
``dim``. Frames must already be ``crop_size x crop_size`` (transformers' RoPE derives the h/w
positions from ``crop_size // patch_size``, so another size would silently get wrong
positions): resize them first.

The paper's anchor is V-JEPA 2.1 ViT-G/16 at 384 px (d = 1664, 576 tokens per frame); 2.1 is
distributed by ``facebookresearch/vjepa2`` (torch.hub), while transformers' ``VJEPA2Model``
implements 2.0, whose ``vitg-fpc64-384`` (:data:`CHECKPOINTS`) is the closest drop-in. Nothing is
downloaded at run time: fetch the weights into the Hugging Face cache once, then::

    fx = VJEPA2FeatureExtractor.from_pretrained("facebook/vjepa2-vitg-fpc64-384",
                                                device="cuda", dtype=torch.bfloat16)
    tokens = fx.encode(frames_uint8)          # (b, t/2, 576, 1408), float32 on CPU
"""

from __future__ import annotations

import numpy as np
import torch

from leapbot_lite.config import check
from leapbot_lite.jepa.model import check_clips, normalise

# The public V-JEPA 2 checkpoints on the Hub (ViT patch 16, tubelet 2): crop size and width d.
CHECKPOINTS = {
    "facebook/vjepa2-vitl-fpc64-256": {"crop_size": 256, "dim": 1024},
    "facebook/vjepa2-vith-fpc64-256": {"crop_size": 256, "dim": 1280},
    "facebook/vjepa2-vitg-fpc64-256": {"crop_size": 256, "dim": 1408},
    "facebook/vjepa2-vitg-fpc64-384": {"crop_size": 384, "dim": 1408},
}


def require_transformers():
    """Import transformers' V-JEPA 2 classes, or explain how to install the extra."""
    try:
        from transformers import VJEPA2Config, VJEPA2Model
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError("leapbot_lite.jepa.vjepa2 needs the optional extra 'vjepa2': "
                          "pip install 'leapbot-lite[vjepa2]' (transformers >= 4.53)") from e
    return VJEPA2Config, VJEPA2Model


class VJEPA2FeatureExtractor:
    """``encode(frames uint8 (b, t, H, W, 3)) -> float32 (b, t', n, d)`` with a V-JEPA 2 model."""

    def __init__(self, model, device: str | torch.device = "cpu", dtype: torch.dtype = torch.float32,
                 batch_size: int = 8):
        cfg = model.config
        self.model = model.eval().requires_grad_(False).to(device=device, dtype=dtype)
        self.config = cfg
        self.device, self.dtype, self.batch_size = torch.device(device), dtype, batch_size
        self.crop, self.patch, self.tubelet = int(cfg.crop_size), int(cfg.patch_size), int(cfg.tubelet_size)

    @classmethod
    def from_config(cls, config, **kw) -> "VJEPA2FeatureExtractor":
        """A randomly initialised model (no download): for tests and shape checks."""
        _, VJEPA2Model = require_transformers()
        return cls(VJEPA2Model(config), **kw)

    @classmethod
    def from_pretrained(cls, name: str, device: str = "cuda", dtype: torch.dtype = torch.bfloat16,
                        batch_size: int = 8, **hf_kwargs) -> "VJEPA2FeatureExtractor":
        """Load a Hub checkpoint (see the module docstring for names); needs cached weights."""
        _, VJEPA2Model = require_transformers()
        model = VJEPA2Model.from_pretrained(name, dtype=dtype, **hf_kwargs)
        return cls(model, device=device, dtype=dtype, batch_size=batch_size)

    @property
    def dim(self) -> int:
        return int(self.config.hidden_size)

    @property
    def grid(self) -> tuple[int, int, int]:
        g = self.crop // self.patch
        return (1, g, g)  # per 2-frame tubelet (a single image is repeated to one tubelet)

    def check_frames(self, frames) -> torch.Tensor:
        """Validate dtype, rank, channel order and size; returns a uint8 tensor."""
        x = frames if isinstance(frames, torch.Tensor) else torch.from_numpy(np.asarray(frames))
        check_clips(x, "frames", "uint8 RGB in 0..255 (normalisation is done here)",
                    " use x.permute(0, 1, 3, 4, 2)")
        check(tuple(x.shape[2:4]) == (self.crop, self.crop), "frames.shape[2:4]",
              f"({self.crop}, {self.crop}) = config.crop_size (resize first; other sizes give "
              "wrong RoPE positions)", tuple(x.shape[2:4]))
        t = x.shape[1]
        check(t == 1 or t % self.tubelet == 0, "frames.shape[1]",
              f"1 or a multiple of tubelet_size={self.tubelet}", t)
        return x

    @torch.inference_mode()
    def encode(self, frames, batch_size: int | None = None) -> torch.Tensor:
        x = self.check_frames(frames)
        b, t = x.shape[:2]
        bs = batch_size or self.batch_size
        outs = []
        for i in range(0, b, bs):
            xi = normalise(x[i:i + bs].to(self.device)).to(self.dtype)  # (b, t, 3, H, W)
            outs.append(self.model.get_vision_features(xi).float().cpu())
        z = torch.cat(outs)  # (b, t'*n, d), frame-major
        _, h, w = self.grid
        return z.view(b, max(t // self.tubelet, 1), h * w, self.dim)
