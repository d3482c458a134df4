"""Pipeline stages ``suite`` -> ``jepa`` (base JEPA) -> ``jepa-lora`` (Stage I adaptation).

* ``suite``: dm_control-suite videos, the stand-in for V-JEPA 2's web-scale pretraining video;
* ``jepa``: a JEPA trained from scratch on them; the artifact holds the Trainer's files
  (``model.safetensors`` = context + target encoder + predictor) and the EMA target encoder
  (``encoder.safetensors``, :mod:`.features`);
* ``jepa-lora``: paper Stage I, LoRA + predictor on UR5 frames of both cameras at 7:3; the
  exported encoder has LoRA merged.
"""

from __future__ import annotations

import copy
import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

from leapbot_lite.config import check, config_to_dict
from leapbot_lite.engine.train_config import TrainConfig, preset_row
from leapbot_lite.jepa.lora import LoRAConfig
from leapbot_lite.jepa.masks import MaskConfig
from leapbot_lite.jepa.suite_videos import SuiteConfig
from leapbot_lite.jepa.vit import JEPAConfig

log = logging.getLogger(__name__)


# The presets of both training stages, per scale: the stage's own fields and its TrainConfig
# (the model configs come from their modules' presets: JEPAConfig, LoRAConfig, MaskConfig).
# paper, jepa: the paper starts from the released V-JEPA 2.1 ViT-G checkpoint (no base training
# of its own); these are the appendix's optimiser values (AdamW 1e-4, wd 0.05, batch 256, 5k
# warm-up) and V-JEPA's EMA 0.998 -> 1. Steps are not stated.
# paper, jepa-lora: Stage I, frozen ViT-G + LoRA + predictor, 7:3 views; appendix optimiser values.
JEPA_PRESETS = {
    "toy": dict(ema_start=0.99, train=dict(steps=40, batch_size=16, lr=1e-3, warmup_steps=5,
                                           min_lr_ratio=0.05, log_every=5, ckpt_every=20)),
    "small": dict(ema_start=0.996, train=dict(steps=300, batch_size=32, lr=1e-3, warmup_steps=30,
                                              min_lr_ratio=0.05, log_every=10, ckpt_every=200)),
    "paper": dict(ema_start=0.998, train=dict(steps=200_000, batch_size=256, lr=1e-4,
                                              warmup_steps=5000, min_lr_ratio=0.0,
                                              log_every=100, ckpt_every=5000)),
}
LORA_PRESETS = {
    "toy": dict(max_episodes=12, ema_start=0.9,
                train=dict(steps=30, batch_size=16, lr=2e-3, weight_decay=0.0, warmup_steps=3,
                           min_lr_ratio=0.05, log_every=5, ckpt_every=15)),
    "small": dict(max_episodes=100, start_stride=2, ema_start=0.98,
                  train=dict(steps=200, batch_size=32, lr=2e-3, weight_decay=0.0,
                             warmup_steps=20, min_lr_ratio=0.05, log_every=10, ckpt_every=200)),
    "paper": dict(max_episodes=2000, ema_start=0.998,
                  train=dict(steps=100_000, batch_size=256, lr=1e-4, weight_decay=0.05,
                             warmup_steps=5000, min_lr_ratio=0.0, log_every=100,
                             ckpt_every=5000)),
}


@dataclass
class JEPAStageConfig:
    """Stage ``jepa``: architecture (``model``), masks, EMA schedule and optimisation
    (``train``) of the base JEPA."""

    model: JEPAConfig = field(default_factory=JEPAConfig)
    mask: MaskConfig = field(default_factory=MaskConfig)
    train: TrainConfig = field(
        default_factory=lambda: TrainConfig(**JEPA_PRESETS["toy"]["train"]))
    ema_start: float = 0.996
    ema_end: float = 1.0
    clip_stride: int = 1  # frame step inside a training clip
    # LeJEPA's SIGReg on the standardised pooled embedding (jepa.model.pooled_sigreg), against
    # collapse; not in the paper, whose anchor is the pretrained V-JEPA 2.1. 0 = off
    sigreg_weight: float = 0.0

    def __post_init__(self):
        check(0 <= self.ema_start <= self.ema_end <= 1, "ema_start/ema_end",
              "0 <= ema_start <= ema_end <= 1", (self.ema_start, self.ema_end))
        check(self.sigreg_weight >= 0, "sigreg_weight", ">= 0", self.sigreg_weight)
        check(self.clip_stride >= 1, "clip_stride", ">= 1", self.clip_stride)
        check(self.train.batch_size >= len(self.mask.specs), "train.batch_size",
              f">= number of mask generators ({len(self.mask.specs)})", self.train.batch_size)

    @classmethod
    def preset(cls, scale: str) -> "JEPAStageConfig":
        return cls(JEPAConfig.preset(scale), MaskConfig.preset(scale),
                   **preset_row(JEPA_PRESETS, scale))


@dataclass
class LoRAStageConfig:
    """Stage ``jepa-lora`` (paper Stage I): LoRA (``lora``) + predictor on UR5 frames, 7:3
    views, optimisation in ``train``."""

    lora: LoRAConfig = field(default_factory=LoRAConfig)
    mask: MaskConfig = field(default_factory=MaskConfig)
    train: TrainConfig = field(
        default_factory=lambda: TrainConfig(**LORA_PRESETS["toy"]["train"]))
    view_ratio: tuple[int, int] = (7, 3)  # third-person : wrist (paper, Stage I)
    held_out: float = 0.2  # demos episodes kept out of Stage I (the probes test on them)
    split_seed: int = 0
    max_episodes: int = 100  # demos episodes loaded for Stage I (memory)
    start_stride: int = 1
    ema_start: float = 0.98
    ema_end: float = 1.0

    def __post_init__(self):
        self.view_ratio = tuple(self.view_ratio)
        check(len(self.view_ratio) == 2 and self.view_ratio[0] > 0 and self.view_ratio[1] >= 0,
              "view_ratio", "(third > 0, wrist >= 0)", self.view_ratio)
        check(0 <= self.held_out < 1, "held_out", "a fraction in [0, 1)", self.held_out)
        check(self.max_episodes >= 1, "max_episodes", ">= 1", self.max_episodes)
        check(0 <= self.ema_start <= self.ema_end <= 1, "ema_start/ema_end",
              "0 <= ema_start <= ema_end <= 1", (self.ema_start, self.ema_end))

    @classmethod
    def preset(cls, scale: str) -> "LoRAStageConfig":
        return cls(LoRAConfig.preset(scale), MaskConfig.preset(scale),
                   **preset_row(LORA_PRESETS, scale))


def suite_config(scale: str) -> SuiteConfig:
    return SuiteConfig.preset(scale)


def jepa_config(scale: str) -> JEPAStageConfig:
    return JEPAStageConfig.preset(scale)


def lora_config(scale: str) -> LoRAStageConfig:
    return LoRAStageConfig.preset(scale)


def build_suite(ctx) -> dict:
    from leapbot_lite.jepa.suite_videos import build_suite_videos

    return build_suite_videos(ctx.config, ctx.out_dir, show_progress=ctx.progress)


def build_jepa(ctx) -> dict:
    """Train the base JEPA on the suite videos; export the EMA target encoder."""
    from leapbot_lite.jepa.features import save_encoder
    from leapbot_lite.jepa.model import JEPA, EMAConfig, JEPAObjective
    from leapbot_lite.jepa.suite_videos import ClipDataset, load_suite_videos
    from leapbot_lite.jepa.probes import pooled_rank
    from leapbot_lite.jepa.vit import count_params

    cfg: JEPAStageConfig = ctx.config
    videos, _ = load_suite_videos(ctx.deps["suite"])
    check(videos.shape[2] == cfg.model.image_size, "suite.image_size",
          f"the JEPA's image_size {cfg.model.image_size}", videos.shape[2])
    ds = ClipDataset(videos, cfg.model.frames_per_clip, cfg.clip_stride)
    ctx.seed()
    model = JEPA(cfg.model, JEPAObjective(cfg.mask, EMAConfig(cfg.ema_start, cfg.ema_end),
                                          cfg.train.seed, cfg.sigreg_weight))
    res = ctx.fit(model, ds, cfg)
    save_encoder(res.model.target_encoder, ctx.out_dir,
                 {"kind": "base", "stage": "jepa", "steps": res.steps})
    probe = ds.videos[:, : ds.t * ds.stride : ds.stride]  # the first clip of every video
    return {**res.summary(), "clips": len(ds), "encoder_params": count_params(model.encoder),
            "predictor_params": count_params(model.predictor),
            "effective_rank_suite": pooled_rank(res.model.target_encoder, probe)}


def load_base_jepa(artifact_dir: Path):
    """The full base JEPA (context + target encoder + predictor) of a ``jepa`` artifact."""
    from leapbot_lite.engine.checkpoint import load_model_weights
    from leapbot_lite.jepa.model import JEPA

    info = json.loads((Path(artifact_dir) / "encoder.json").read_text())
    model = JEPA(JEPAConfig(**info["jepa"]))
    return load_model_weights(model, artifact_dir)


def build_lora(ctx) -> dict:
    """Stage I: LoRA + predictor on UR5 frames (7:3 views); export the merged encoder."""
    from leapbot_lite.data import EpisodeDir, split_episodes
    from leapbot_lite.jepa.features import save_encoder
    from leapbot_lite.jepa.lora import adapt_jepa, lora_parameter_names, merge_lora
    from leapbot_lite.jepa.model import EMAConfig, JEPAObjective
    from leapbot_lite.jepa.robot_frames import RobotClipDataset, load_view_frames

    cfg: LoRAStageConfig = ctx.config
    base = load_base_jepa(ctx.deps["jepa"])
    d = EpisodeDir(ctx.deps["demos"])  # Stage I data: the demos episodes not held out
    train, _ = split_episodes(d, held_out=cfg.held_out, seed=cfg.split_seed, only_success=False)
    ds = RobotClipDataset(load_view_frames(d, train[: cfg.max_episodes]),
                          base.cfg.frames_per_clip, cfg.view_ratio, cfg.start_stride,
                          cfg.train.seed)
    ctx.seed()
    model = adapt_jepa(base, cfg.lora)
    model.objective = JEPAObjective(cfg.mask, EMAConfig(cfg.ema_start, cfg.ema_end),
                                    cfg.train.seed)
    trainable = sum(p.numel() for p in model.parameters() if p.requires_grad)
    res = ctx.fit(model, ds, cfg)
    merged = merge_lora(copy.deepcopy(res.model.target_encoder))
    save_encoder(merged, ctx.out_dir, {"kind": "lora", "stage": "jepa-lora", "steps": res.steps,
                                       "lora": config_to_dict(cfg.lora)})
    third, wrist = ds.view_counts()
    return {**res.summary(), "clips": len(ds), "clips_third": third, "clips_wrist": wrist,
            "trainable_params": trainable,
            "lora_tensors": len(lora_parameter_names(model.encoder)),
            "effective_rank": held_out_ranks(cfg, ctx.deps["demos"], base.target_encoder, merged)}


def held_out_ranks(cfg: LoRAStageConfig, demos_dir: Path, base, adapted) -> dict:
    """The collapse check: effective rank of the base and the adapted encoder's mean-pooled
    features, per view, on clips of up to 20 episodes that Stage I held out."""
    from leapbot_lite.jepa.probes import pooled_rank

    out = {}
    for view in ("third", "wrist"):
        clips = held_out_clips(cfg, demos_dir, view, base.cfg.frames_per_clip)
        out[view] = {"base": pooled_rank(base, clips), "adapted": pooled_rank(adapted, clips)}
    return out


def held_out_clips(cfg: LoRAStageConfig, demos_dir: Path, view: str, frames_per_clip: int,
                   episodes: int = 20, stride: int = 4):
    """Clips (n, t, H, W, 3) uint8 of ``view`` ending at every ``stride``-th step of the last
    ``episodes`` demos episodes that Stage I held out."""
    from leapbot_lite.data import EpisodeDir, split_episodes
    from leapbot_lite.jepa.probes import episode_clips

    d = EpisodeDir(demos_dir)
    _, held = split_episodes(d, held_out=cfg.held_out, seed=cfg.split_seed, only_success=False)
    return episode_clips(d, held[-episodes:], view, frames_per_clip, stride)
