"""Pipeline stage ``isae`` (paper Stage II, "Generative Alignment via ISAE").

``build(ctx)`` encodes the demos' frames of both camera views with the frozen, LoRA-merged
JEPA (``ctx.deps["jepa-lora"]``), caches the tokens in ``tokens.safetensors`` (train / eval
clips), and trains one shared-weight :class:`~leapbot_lite.isae.model.ISAE` on the engine's
Trainer (``model.safetensors``, ``isae_config.json``; :func:`load_isae` reads them back). The
ablation is ``leapbot train isae --set model.lambda_iso=0``.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from leapbot_lite.config import ConfigError, check, config_to_dict
from leapbot_lite.engine.train_config import TrainConfig, preset_row
from leapbot_lite.io import atomic_path, atomic_write_json
from leapbot_lite.isae.model import ISAE, ISAEConfig

log = logging.getLogger(__name__)

VIEWS = ("third", "wrist")


# The stage's presets, per scale: its own fields and its TrainConfig (the model is
# ``ISAEConfig.preset(scale)``). paper: appendix "Training hyperparameters": 200k steps,
# batch 256, lr 1e-4, 5k warm-up.
PRESETS = {
    "toy": dict(max_clips=96, train=dict(steps=200, batch_size=16, lr=1e-3, warmup_steps=10,
                                         log_every=5, ckpt_every=100, eval_every=100)),
    "small": dict(max_clips=512, train=dict(steps=1200, batch_size=16, lr=5e-4, warmup_steps=50,
                                            log_every=10, ckpt_every=300, eval_every=300)),
    "paper": dict(max_clips=10**6, train=dict(steps=200_000, batch_size=256, lr=1e-4,
                                              warmup_steps=5000, log_every=50, ckpt_every=5000,
                                              eval_every=5000)),
}


@dataclass
class ISAEStageConfig:
    """The ``isae`` stage: the model (``d`` is set from the feature extractor at build time),
    token extraction and optimisation (``train``)."""

    model: ISAEConfig = field(default_factory=ISAEConfig)
    train: TrainConfig = field(default_factory=lambda: TrainConfig(**PRESETS["toy"]["train"]))
    views: tuple[str, ...] = VIEWS  # every view goes through the same ISAE (no view weights)
    clip_stride: int = 4  # frames between the starts of consecutive clips of an episode
    max_clips: int = 256  # clips per view kept (evenly spaced over all episodes)
    eval_fraction: float = 0.125  # last episodes held out for evaluation / the comparison
    feature_batch: int = 16  # clips per JEPA forward pass

    def __post_init__(self):
        self.views = tuple(self.views)
        check(len(self.views) >= 1 and all(v in VIEWS for v in self.views), "views",
              f"a non-empty subset of {VIEWS}", self.views)
        for name in ("clip_stride", "max_clips", "feature_batch"):
            check(int(getattr(self, name)) >= 1, name, ">= 1", getattr(self, name))
        check(0.0 < self.eval_fraction < 1.0, "eval_fraction", "in (0, 1)", self.eval_fraction)

    @classmethod
    def preset(cls, scale: str) -> ISAEStageConfig:
        row = preset_row(PRESETS, scale)
        return cls(ISAEConfig.preset(scale), **row)


def config(scale: str) -> ISAEStageConfig:
    """The ``isae`` preset for ``scale`` (``--set model.lambda_iso=0`` = no SIGReg)."""
    return ISAEStageConfig.preset(scale)


def clip_length(fx) -> int:
    """Frames per clip the feature extractor expects (``fx.config`` field, else the grid's t')."""
    for name in ("frames", "num_frames", "clip_frames", "clip_len", "frames_per_clip"):
        value = getattr(getattr(fx, "config", None), name, None)
        if isinstance(value, int) and value >= 1:
            return value
    tubelet = getattr(getattr(fx, "config", None), "tubelet", 1)
    return int(fx.grid[0]) * int(tubelet if isinstance(tubelet, int) else 1)


def clip_starts(lengths: list[int], clip: int, stride: int) -> list[tuple[int, int]]:
    """``(episode, first frame)`` of every full clip (one at 0 for episodes shorter than
    ``clip``)."""
    return [(e, s) for e, n in enumerate(lengths) for s in range(0, max(1, n - clip + 1), stride)]


def _even_subset(items: list, k: int) -> list:
    if len(items) <= k:
        return items
    idx = np.linspace(0, len(items) - 1, k).round().astype(int)
    return [items[i] for i in idx]


@torch.no_grad()
def extract_tokens(fx, episodes, views=VIEWS, clip_stride: int = 4, max_clips: int = 256,
                   feature_batch: int = 16, progress: bool = True) -> torch.Tensor:
    """JEPA tokens of demonstration clips: ``(clips * V, t' * h * w, D)`` float32.

    ``episodes``: an :class:`~leapbot_lite.data.EpisodeDir` (or a list of episode dicts with
    ``"third"`` / ``"wrist"`` uint8 ``(T, H, W, 3)``). Frames past an episode's end repeat the
    last frame. Views are stacked as separate samples: the ISAE is shared across views.
    """
    from leapbot_lite.progress import progress as bar

    if hasattr(episodes, "episode"):
        get = functools.partial(episodes.episode, keys=tuple(views))
    else:
        get = episodes.__getitem__
    lengths = (episodes.lengths() if hasattr(episodes, "lengths")
               else [len(e[views[0]]) for e in episodes])
    check(len(lengths) >= 1, "episodes", "at least one episode", len(lengths))
    clip = clip_length(fx)
    starts = _even_subset(clip_starts(lengths, clip, clip_stride), max_clips)
    out, cache = [], {}
    for b0 in bar(range(0, len(starts), feature_batch), desc="isae: JEPA tokens", enable=progress):
        chunk = starts[b0 : b0 + feature_batch]
        frames = {view: [] for view in views}
        for e, s in chunk:
            if e not in cache:
                cache.clear()
                cache[e] = get(e)
            for view in views:
                video = np.asarray(cache[e][view])
                frames[view].append(video[np.clip(np.arange(s, s + clip), 0, len(video) - 1)])
        for view in views:
            F = torch.as_tensor(fx.encode(np.stack(frames[view])))  # (b, t', n, D)
            check(F.dim() == 4 and F.shape[-1] == fx.dim, "fx.encode output",
                  f"(b, t', n, D={fx.dim})", tuple(F.shape))
            out.append(F.reshape(F.shape[0], -1, F.shape[-1]).float())
    return torch.cat(out)


class TokenDataset:
    """``dataset[i] -> {"tokens": (n, D)}`` over a ``(clips, n, D)`` tensor."""

    def __init__(self, tokens: torch.Tensor):
        check(tokens.dim() == 3, "tokens.shape", "(clips, n, D)", tuple(tokens.shape))
        self.tokens = tokens

    def __len__(self) -> int:
        return len(self.tokens)

    def __getitem__(self, i: int) -> dict:
        return {"tokens": self.tokens[i]}


class _Subset:
    def __init__(self, base, idx):
        self.base, self.idx = base, list(idx)

    def __len__(self):
        return len(self.idx)

    def episode(self, i, keys=None):
        return self.base.episode(self.idx[i], keys=keys)

    def lengths(self):
        full = self.base.lengths()
        return [full[i] for i in self.idx]


def load_or_extract_tokens(ctx_out: Path, fx, demos, c: ISAEStageConfig,
                           progress: bool = True) -> dict:
    """``{"train": (clips, n, D), "eval": ...}``, cached atomically in ``tokens.safetensors``."""
    from safetensors.torch import load_file, save_file

    path = Path(ctx_out) / "tokens.safetensors"
    if path.exists():
        return load_file(str(path))
    n_eps = len(demos)  # the last episodes are held out for evaluation
    n_eval = max(1, round(n_eps * c.eval_fraction)) if n_eps > 1 else 0
    train_idx, eval_idx = list(range(n_eps - n_eval)), list(range(n_eps - n_eval, n_eps))
    n_eval_clips = max(8, int(c.max_clips * c.eval_fraction))
    splits = {"train": (train_idx, c.max_clips), "eval": (eval_idx or train_idx[-1:], n_eval_clips)}
    tokens = {
        name: extract_tokens(fx, _Subset(demos, idx), c.views, c.clip_stride, n, c.feature_batch,
                             progress)
        for name, (idx, n) in splits.items()
    }
    with atomic_path(path) as tmp:
        save_file({k: v.contiguous() for k, v in tokens.items()}, str(tmp))
    return tokens


def build(ctx) -> dict:
    """Stage ``isae``: JEPA tokens of the demos (both views) -> trained ISAE in ``ctx.out_dir``."""
    from leapbot_lite.data import EpisodeDir
    from leapbot_lite.isae.isotropy import isotropy_report
    from leapbot_lite.isae.isotropy import summary as iso_summary
    from leapbot_lite.jepa import load_feature_extractor

    c: ISAEStageConfig = ctx.config
    fx = load_feature_extractor(ctx.deps["jepa-lora"])
    demos = EpisodeDir(ctx.deps["demos"])
    tokens = load_or_extract_tokens(ctx.out_dir, fx, demos, c, ctx.progress)
    if c.model.d != fx.dim:
        log.info("isae: token width d=%d taken from the feature extractor (preset %d)", fx.dim,
                 c.model.d)
    model_cfg = dataclasses.replace(c.model, d=int(fx.dim))
    ctx.seed()
    model = ISAE(model_cfg)
    model.fit_token_stats(tokens["train"])  # the standardisation, on the train tokens
    atomic_write_json(Path(ctx.out_dir) / "isae_config.json", config_to_dict(model_cfg))
    result = ctx.fit(model, TokenDataset(tokens["train"]), {"isae": model_cfg, "stage": c},
                     eval_dataset=TokenDataset(tokens["eval"]))
    model.eval()
    summary = {**result.summary(), "reconstruction": model.reconstruction_cosine(tokens["eval"])}
    with torch.no_grad():
        mu = model.encode(tokens["eval"])[0].reshape(-1, model_cfg.d_z)
    return {**summary, "isotropy_eval": iso_summary(isotropy_report(mu)),
            "tokens": {k: list(v.shape) for k, v in tokens.items()}, "grid": list(fx.grid)}


def load_isae(artifact_dir) -> ISAE:
    """The trained ISAE of an ``isae`` artifact directory (eval mode, weights verified)."""
    from leapbot_lite.engine.checkpoint import load_model_weights

    artifact_dir = Path(artifact_dir)
    cfg_path = artifact_dir / "isae_config.json"
    if not cfg_path.exists():
        raise ConfigError(f"{cfg_path}: expected an isae artifact (isae_config.json), file missing")
    model = ISAE(ISAEConfig(**json.loads(cfg_path.read_text())))
    load_model_weights(model, artifact_dir / "model.safetensors")
    return model.eval()
