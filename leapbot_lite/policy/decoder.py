"""A picture of an ISAE latent: a small convolutional decoder from latents to camera frames.

Not in the paper (a visualisation probe; the ISAE decodes to JEPA tokens, never to pixels).
Trained afterwards on the demos' latents and frames, with both encoders frozen:

    z (b, h, w, d_z) --1x1 conv--> (c_0, h, w) --[2x upsample, 3x3 conv, GELU] x k--> sigmoid
    x_hat (b, S, S, 3) in [0, 1],    S = h * 2^k
    L_dec = || x_hat - x / 255 ||^2
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from leapbot_lite.config import check, config_from_dict, config_to_dict, seed_everything
from leapbot_lite.engine.train_config import TrainConfig
from leapbot_lite.io import atomic_write_json, read_json
from leapbot_lite.policy.latents import LatentDataset
from leapbot_lite.policy.raw_visual import pixel_table


@dataclass
class DecoderConfig:
    """Latent grid and width in, image size out; ``width`` channels, halved after each 2x
    upsampling but the first (at least 8)."""

    d_z: int = 32
    grid: tuple[int, int] = (8, 8)
    image_size: int = 64
    width: int = 64

    def __post_init__(self):
        self.grid = tuple(int(g) for g in self.grid)
        check(len(self.grid) == 2 and self.grid[0] == self.grid[1] and self.grid[0] >= 1, "grid",
              "(h, w) with h == w >= 1", self.grid)
        k = math.log2(self.image_size / self.grid[0])
        check(k >= 1 and k == int(k), "image_size", f"grid * 2^k (k >= 1) = {self.grid[0]} * 2^k",
              self.image_size)
        check(isinstance(self.width, int) and self.width >= 8, "width", "an int >= 8", self.width)

    @property
    def channels(self) -> tuple[int, ...]:
        k = int(math.log2(self.image_size / self.grid[0]))
        return tuple(max(8, self.width // 2**i) for i in range(k))


class LatentDecoder(nn.Module):
    """``z (b, h, w, d_z)`` -> ``x_hat (b, S, S, 3)`` in [0, 1] (module docstring)."""

    def __init__(self, cfg: DecoderConfig):
        super().__init__()
        self.cfg = cfg
        layers: list[nn.Module] = [nn.Conv2d(cfg.d_z, cfg.width, 1)]
        width = cfg.width
        for c in cfg.channels:
            layers += [nn.Upsample(scale_factor=2, mode="nearest"),
                       nn.Conv2d(width, c, 3, padding=1), nn.GELU()]
            width = c
        layers.append(nn.Conv2d(width, 3, 3, padding=1))
        self.net = nn.Sequential(*layers)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        h, w = self.cfg.grid
        check(z.ndim == 4 and tuple(z.shape[1:]) == (h, w, self.cfg.d_z), "z",
              f"(b, {h}, {w}, {self.cfg.d_z})", tuple(z.shape))
        x = self.net(z.float().permute(0, 3, 1, 2))
        return torch.sigmoid(x).permute(0, 2, 3, 1)

    def loss(self, batch: dict) -> tuple[torch.Tensor, dict[str, float]]:
        """``batch``: ``z (b, h, w, d_z)``, ``image (b, S, S, 3)`` uint8 -> (L_dec, metrics)."""
        x = batch["image"].float() / 255.0
        L = (self(batch["z"]) - x).pow(2).mean()
        return L, {"mse": float(L.detach()), "total": float(L.detach())}


@torch.no_grad()
def decode_images(decoder: LatentDecoder, z: torch.Tensor) -> np.ndarray:
    """Latents ``(..., h, w, d_z)`` -> uint8 images ``(..., S, S, 3)``."""
    z = torch.as_tensor(z).float()
    lead = z.shape[:-3]
    x = decoder(z.reshape(-1, *z.shape[-3:]))
    return (x * 255).round().clamp(0, 255).to(torch.uint8).reshape(*lead, *x.shape[1:]).numpy()


# The stage's presets per scale: frames per view kept (evenly spaced) and the TrainConfig.
PRESETS = {
    "toy": dict(width=32, max_frames=256, train=dict(steps=150, batch_size=16, lr=2e-3,
                                                     warmup_steps=10, log_every=10,
                                                     ckpt_every=50, eval_every=75)),
    "small": dict(width=64, max_frames=6000, train=dict(steps=2000, batch_size=32, lr=2e-3,
                                                        warmup_steps=50, log_every=20,
                                                        ckpt_every=250, eval_every=500)),
    "paper": dict(width=128, max_frames=10**6, train=dict(steps=50_000, batch_size=64, lr=1e-3,
                                                          warmup_steps=1000, log_every=100,
                                                          ckpt_every=5000, eval_every=5000)),
}
DECODER_CONFIG = "decoder_config.json"


@dataclass
class DecoderStageConfig:
    """The ``decoder`` stage: the model (``d_z``, ``grid``, ``image_size`` set from the latents
    at build time), the frames it sees, ``train``."""

    model: DecoderConfig = field(default_factory=DecoderConfig)
    train: TrainConfig = field(default_factory=lambda: TrainConfig(**PRESETS["toy"]["train"]))
    max_frames: int = 256  # per view, evenly spaced over the latent dataset's frames
    eval_fraction: float = 0.1  # the last episodes' frames are held out

    def __post_init__(self):
        check(isinstance(self.max_frames, int) and self.max_frames >= 2, "max_frames",
              "an int >= 2", self.max_frames)
        check(0.0 < self.eval_fraction < 1.0, "eval_fraction", "in (0, 1)", self.eval_fraction)

    @classmethod
    def preset(cls, scale: str) -> "DecoderStageConfig":
        check(scale in PRESETS, "scale", f"one of {tuple(PRESETS)}", scale)
        row = dict(PRESETS[scale])
        return cls(DecoderConfig(width=row.pop("width")), TrainConfig(**row.pop("train")), **row)


def config(scale: str) -> DecoderStageConfig:
    return DecoderStageConfig.preset(scale)


class FrameDataset(torch.utils.data.Dataset):
    """Items ``{"z": (h, w, d_z), "image": (S, S, 3) uint8}``, one per frame and view."""

    def __init__(self, z: torch.Tensor, pixels: torch.Tensor):
        self.z, self.pixels = z, pixels

    def __len__(self) -> int:
        return self.z.shape[0] * self.z.shape[1]

    def __getitem__(self, i: int) -> dict:
        r, v = divmod(i, self.z.shape[1])
        return {"z": self.z[r, v], "image": self.pixels[r, v]}


def frame_split(lat, cfg: DecoderStageConfig) -> dict[str, FrameDataset]:
    """Train and held-out (the last ``eval_fraction`` of the episodes) frames of a
    ``LatentDataset``, ``max_frames`` of each, evenly spaced."""
    from leapbot_lite.data.episodes import episode_filename, read_episode

    t = lat._t
    episodes = lat.meta["episodes"]
    n_eval = max(1, round(len(episodes) * cfg.eval_fraction))
    held = torch.as_tensor(episodes[-n_eval:])
    demos = lat.meta["sources"]["demos"]["path"]
    views = tuple(lat.meta["config"]["views"])
    first = read_episode(Path(demos) / episode_filename(episodes[0]), keys=views[:1])
    size = int(np.asarray(first[views[0]]).shape[1])  # the demos' own frame size
    out = {}
    for name, rows in (("train", ~torch.isin(t["frame_episode"], held)),
                       ("eval", torch.isin(t["frame_episode"], held))):
        idx = torch.nonzero(rows).flatten()
        keep = max(2, cfg.max_frames if name == "train" else cfg.max_frames // 8)
        idx = idx[torch.linspace(0, len(idx) - 1, min(keep, len(idx))).round().long()]
        z = lat.frames[idx][:, :, 0]  # (n, v, h, w, d_z): the clip's one latent frame
        pix = pixel_table(demos, t["frame_episode"][idx], t["frame_step"][idx], size, views)
        out[name] = FrameDataset(z, pix)
    return out


def build(ctx) -> dict:
    """Stage ``decoder``: latents and frames of the demos -> trained ``LatentDecoder``."""
    from leapbot_lite.engine.trainer import Trainer

    c: DecoderStageConfig = ctx.config
    lat = LatentDataset(ctx.deps["latents"])
    data = frame_split(lat, c)
    _, h, w, d_z = data["train"].z.shape[1:]
    model_cfg = dataclasses.replace(c.model, d_z=int(d_z), grid=(int(h), int(w)),
                                    image_size=int(data["train"].pixels.shape[-2]))
    tc = ctx.train_config()
    seed_everything(tc.seed)
    model = LatentDecoder(model_cfg)
    atomic_write_json(Path(ctx.out_dir) / DECODER_CONFIG, config_to_dict(model_cfg))
    result = Trainer(model, data["train"], tc, ctx.out_dir, eval_dataset=data["eval"],
                     config_record={"decoder": config_to_dict(model_cfg),
                                    "stage": config_to_dict(c)}).fit(resume=ctx.resume,
                                                                    progress=ctx.progress)
    model.eval()
    with torch.no_grad():
        ev = data["eval"]
        x = torch.stack([ev[i]["image"] for i in range(len(ev))]).float() / 255
        x_hat = model(torch.stack([ev[i]["z"] for i in range(len(ev))]))
        mse = float((x_hat - x).pow(2).mean())
    return {**result.summary(), "heldout_mse": mse,
            "heldout_psnr_db": round(10 * math.log10(1.0 / max(mse, 1e-12)), 2),
            "frames": {k: len(v) for k, v in data.items()}}


def load_decoder(artifact_dir) -> LatentDecoder:
    """The trained decoder of a ``decoder`` artifact directory (eval mode, weights verified)."""
    from leapbot_lite.engine.checkpoint import load_model_weights

    artifact_dir = Path(artifact_dir)
    rec = read_json(artifact_dir / DECODER_CONFIG, "a decoder config (decoder_config.json)")
    model = LatentDecoder(config_from_dict(DecoderConfig, rec, "decoder."))
    load_model_weights(model, artifact_dir / "model.safetensors")
    return model.eval()
