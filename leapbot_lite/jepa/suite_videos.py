"""The base pretraining domain: short dm_control-suite videos, standing in for web-scale video.

The paper's anchor starts from V-JEPA 2.1, pretrained on internet video; here the "internet" is
dm_control's suite (other bodies, cameras and colours than the UR5 scene). Each video is a
rollout with uniformly random actions (held for ``action_repeat`` physics steps) from camera 0;
domain ``k`` is seeded with ``seed + 1000 * k``. Stage ``suite`` writes ``<domain>.npz``
(``videos (n, L, H, W, 3) uint8``, atomically, one domain at a time) and ``manifest.json``.
"""

from __future__ import annotations

import logging
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from leapbot_lite.config import ConfigError, check
from leapbot_lite.io import atomic_path, atomic_write_json, read_json
from leapbot_lite.progress import progress

log = logging.getLogger(__name__)

# (domain, task) pairs of the suite with a visible body from camera 0.
SUITE_TASKS = {
    "cartpole": "swingup", "walker": "walk", "cheetah": "run", "finger": "spin",
    "reacher": "easy", "hopper": "hop", "ball_in_cup": "catch", "acrobot": "swingup",
    "pendulum": "swingup", "fish": "swim",
}


@dataclass
class SuiteConfig:
    """Stage ``suite``: which domains, how many videos, how long, at which resolution."""

    domains: tuple[str, ...] = ("cartpole", "walker", "cheetah", "finger", "reacher", "hopper")
    videos_per_domain: int = 8
    frames_per_video: int = 24
    image_size: int = 64
    action_repeat: int = 4  # physics steps per rendered frame (motion between frames)
    camera_id: int = 0
    seed: int = 0

    def __post_init__(self):
        self.domains = tuple(self.domains)
        bad = [d for d in self.domains if d not in SUITE_TASKS]
        check(not bad and len(self.domains) > 0, "domains", f"a subset of {sorted(SUITE_TASKS)}",
              self.domains)
        check(self.videos_per_domain >= 1, "videos_per_domain", ">= 1", self.videos_per_domain)
        check(self.frames_per_video >= 2, "frames_per_video", ">= 2", self.frames_per_video)
        check(self.image_size >= 8, "image_size", ">= 8", self.image_size)
        check(self.action_repeat >= 1, "action_repeat", ">= 1", self.action_repeat)

    @classmethod
    def preset(cls, scale: str) -> "SuiteConfig":
        if scale == "toy":
            return cls(domains=("cartpole", "walker", "cheetah", "reacher"), videos_per_domain=3,
                       frames_per_video=12)
        if scale == "small":
            return cls(domains=("cartpole", "walker", "cheetah", "finger", "reacher", "hopper",
                                "ball_in_cup", "acrobot"), videos_per_domain=10,
                       frames_per_video=24)
        if scale == "paper":
            # Stand-in for V-JEPA 2's web-video pretraining at the paper's 384 px input.
            return cls(domains=tuple(SUITE_TASKS), videos_per_domain=1000, frames_per_video=64,
                       image_size=384)
        raise ConfigError(f"scale: expected one of ('toy', 'small', 'paper'), got {scale!r}")


def render_domain(cfg: SuiteConfig, domain: str, show_progress: bool = True,
                  on_reset=None) -> np.ndarray:
    """All videos of one domain: uint8 (n, L, H, W, 3). Imports dm_control (only here).

    ``on_reset(physics, seed, video)``, if given, runs after each reset, before the video's
    first frame (``seed``: the domain's seed), e.g. to change the scene's look."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    from dm_control import suite

    d_idx = list(SUITE_TASKS).index(domain)
    s = cfg.image_size
    out = np.zeros((cfg.videos_per_domain, cfg.frames_per_video, s, s, 3), dtype=np.uint8)
    # One environment per domain; resets draw initial states from the task's seeded RNG.
    seed = cfg.seed + 1000 * d_idx
    env = suite.load(domain, SUITE_TASKS[domain], task_kwargs={"random": seed})
    rng = np.random.default_rng(seed)
    spec = env.action_spec()
    env.physics.model.light_castshadow[:] = 0  # no shadow or reflection render passes
    env.physics.model.mat_reflectance[:] = 0
    bar = progress(range(cfg.videos_per_domain), desc=f"suite {domain}", enable=show_progress,
                   leave=False)
    for i in bar:
        env.reset()
        if on_reset is not None:
            on_reset(env.physics, seed, i)
        for f in range(cfg.frames_per_video):
            out[i, f] = env.physics.render(s, s, camera_id=cfg.camera_id)
            a = rng.uniform(spec.minimum, spec.maximum).astype(spec.dtype)
            for _ in range(cfg.action_repeat):
                env.step(a)
    env.close()
    return out


def build_suite_videos(cfg: SuiteConfig, out_dir: Path, show_progress: bool = True) -> dict:
    """Render (or resume) every domain into ``out_dir``; returns the manifest dict."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    for domain in progress(cfg.domains, desc="suite videos", enable=show_progress):
        path = out_dir / f"{domain}.npz"
        if not path.exists():  # atomic writes: an existing file is complete
            videos = render_domain(cfg, domain, show_progress)
            with atomic_path(path) as tmp:
                with open(tmp, "wb") as f:
                    np.savez_compressed(f, videos=videos)
            log.info("suite: wrote %s %s", path.name, videos.shape)
    manifest = {"domains": list(cfg.domains), "videos_per_domain": cfg.videos_per_domain,
                "frames_per_video": cfg.frames_per_video, "image_size": cfg.image_size,
                "frames": cfg.frames_per_video * cfg.videos_per_domain * len(cfg.domains)}
    atomic_write_json(out_dir / "manifest.json", manifest)
    return manifest


def load_suite_videos(artifact_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    """``(videos (n, L, H, W, 3) uint8, domain index (n,))`` from a ``suite`` artifact."""
    artifact_dir = Path(artifact_dir)
    mpath = artifact_dir / "manifest.json"
    manifest = read_json(mpath, "a suite manifest (run stage 'suite')")
    domains = manifest.get("domains") if isinstance(manifest, dict) else None
    check(isinstance(domains, list) and domains and all(
        isinstance(d, str) and re.fullmatch(r"[A-Za-z0-9_.-]+", d) and d not in (".", "..")
        for d in domains), f"{mpath} domains", "a list of plain file names inside the artifact",
        domains)
    vids, dom = [], []
    for i, d in enumerate(domains):
        with np.load(artifact_dir / f"{d}.npz", allow_pickle=False) as z:
            v = z["videos"]
        vids.append(v)
        dom.append(np.full(len(v), i))
    return np.concatenate(vids), np.concatenate(dom)


class ClipDataset(torch.utils.data.Dataset):
    """Clips of ``t`` frames (every ``stride``-th frame) from videos (n, L, H, W, 3) uint8.

    ``ds[i] -> {"video": uint8 (t, H, W, 3)}``; all ``(video, start)`` pairs, in order.
    """

    def __init__(self, videos: np.ndarray, frames_per_clip: int, stride: int = 1):
        check(videos.ndim == 5 and videos.shape[-1] == 3 and videos.dtype == np.uint8, "videos",
              "uint8 (n, L, H, W, 3)", (videos.dtype, videos.shape))
        span = (frames_per_clip - 1) * stride + 1
        check(span <= videos.shape[1], "frames_per_clip",
              f"clips that fit videos of {videos.shape[1]} frames", (frames_per_clip, stride))
        self.videos, self.t, self.stride = videos, frames_per_clip, stride
        starts = np.arange(videos.shape[1] - span + 1)
        self.index = [(v, s) for v in range(len(videos)) for s in starts]

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> dict:
        v, s = self.index[i]
        clip = self.videos[v, s: s + (self.t - 1) * self.stride + 1: self.stride]
        return {"video": torch.from_numpy(np.ascontiguousarray(clip))}
