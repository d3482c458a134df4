"""``leapbot bench train-throughput``: optimiser steps/s of the policy stage's training step.

The step timed is the stage's own (``setup_policy``, ``RepeatedWindows``, ``Trainer.fit``):
batch drawing and collation, ``WorldActionModel.loss``, backward, clipping, AdamW, schedule and
bookkeeping, from one ``on_step_start`` to the next, until the time budget is spent. Latents:
``LEAPBOT_BENCH_LATENTS`` (a ``latents`` artifact) or ``synthetic_latents``. Medians
(``steps_per_s_best`` from the fastest step); single-threaded unless ``LEAPBOT_BENCH_THREADS``.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import statistics
import tempfile
import time
from pathlib import Path

import torch

from leapbot_lite.bench import timed_scale, torch_threads
from leapbot_lite.config import seed_everything
from leapbot_lite.policy.model import PolicyConfig

log = logging.getLogger(__name__)

WARMUP_STEPS = 4  # untimed steps before the clock starts


def synthetic_latents(out_dir: str | Path, scale: str, episodes: int = 24, steps: int = 40,
                      seed: int = 0) -> Path:
    """A ``latents`` artifact of ``scale``'s shapes in ``out_dir`` (returned): Gaussian latents,
    random actions, proprio and ``obj_xy`` (no demos read), ``episodes`` x ``steps`` windows."""
    from safetensors.torch import save_file

    from leapbot_lite.io import atomic_path, atomic_write_json
    from leapbot_lite.mot.synthetic import INSTRUCTIONS
    from leapbot_lite.policy.encode import embed_instructions
    from leapbot_lite.policy.latents import FORMAT_VERSION, META, TENSORS, LatentsConfig
    from leapbot_lite.policy.stages import make_text_encoder

    lcfg, mot = LatentsConfig.preset(scale), PolicyConfig.preset(scale).mot
    g = torch.Generator().manual_seed(seed)
    n, H = episodes * steps, lcfg.horizon
    episode = torch.arange(episodes).repeat_interleave(steps)
    step = torch.arange(steps).repeat(episodes)
    k = torch.arange(H)
    mask = (step[:, None] + k[None]) < steps
    enc, rec = make_text_encoder(lcfg)
    text, text_mask = embed_instructions(enc, list(INSTRUCTIONS))
    tensors = {
        "frames": torch.randn(n, len(lcfg.views), *mot.grid, mot.d_z, generator=g),
        "frame_episode": episode.clone(), "frame_step": step.clone(),
        "obs_frame": torch.arange(n), "fut_frame": episode * steps
        + torch.clamp(step + lcfg.future_k, max=steps - 1),
        "actions": torch.randn(n, H, mot.action_dim, generator=g),
        "action_mask": mask.to(torch.uint8),
        "proprio": torch.randn(n, mot.proprio_dim, generator=g),
        "episode": episode, "step": step, "instruction_id": episode % len(INSTRUCTIONS),
        "obj_xy": 0.3 * torch.rand(n, 4, generator=g) - 0.15,
        "text": text, "text_mask": text_mask.to(torch.uint8)}
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    with atomic_path(out_dir / TENSORS) as tmp:
        save_file({k: v.contiguous() for k, v in tensors.items()}, str(tmp))
    atomic_write_json(out_dir / META, {
        "format_version": FORMAT_VERSION, "config": dataclasses.asdict(lcfg), "sources": {},
        "text_encoder": rec, "instructions": list(INSTRUCTIONS), "grid": list(mot.grid),
        "d_z": mot.d_z, "n_windows": n, "n_frames": n, "n_episodes": episodes,
        "episodes": list(range(episodes)),
        "shapes": {k: list(v.shape) for k, v in tensors.items()}})
    return out_dir


class _BudgetSpent(Exception):
    """Raised by the step hook to end ``Trainer.fit`` once the time budget is spent."""


def measure(scale: str, seconds: float, seed: int = 0, threads: int = 1,
            mask_variant: str | None = None, latents: str | Path | None = None,
            overrides: dict | None = None) -> dict:
    """Steps/s of the policy stage's training step for the preset of ``scale`` with
    ``overrides`` on ``threads`` intra-op threads."""
    with (torch_threads(threads),
          tempfile.TemporaryDirectory(prefix="leapbot-train-bench-") as tmp):
        lat = Path(latents) if latents else synthetic_latents(Path(tmp) / "latents", scale,
                                                              seed=seed)
        return {**_measure(scale, seconds, seed, mask_variant, lat, Path(tmp) / "policy",
                           overrides),
                "data": str(latents) if latents else "synthetic"}


def _measure(scale: str, seconds: float, seed: int, mask_variant: str | None, lat_dir: Path,
             out_dir: Path, overrides: dict | None = None) -> dict:
    from leapbot_lite.engine import Trainer
    from leapbot_lite.policy.latents import LatentDataset, RepeatedWindows
    from leapbot_lite.policy.stages import policy_train_config, setup_policy, split_episodes

    seed_everything(seed)
    pcfg = PolicyConfig.preset(scale, **(overrides or {}))
    if mask_variant:
        pcfg.mot = dataclasses.replace(pcfg.mot, mask_variant=mask_variant)
    full = LatentDataset(lat_dir, verify_sources=False)
    train_eps, held_eps = split_episodes(full.episodes, pcfg.heldout_episodes)
    model, record, train_ds, held_ds = setup_policy(pcfg, lat_dir, full, train_eps, held_eps,
                                                    out_dir)
    mcfg = model.mot_cfg
    drawn = train_ds
    if pcfg.early_repeat > 1 and pcfg.early_steps > 0:
        drawn = RepeatedWindows(train_ds, pcfg.early_steps, pcfg.early_repeat)
    tc = policy_train_config(pcfg.train, pcfg.train.steps)

    times: list[float] = []
    state = {"last": None, "start": None}

    def on_step_start(step: int, total: int) -> None:
        now = time.perf_counter()
        if state["last"] is not None and step > WARMUP_STEPS:
            times.append(now - state["last"])
        if step == WARMUP_STEPS:
            state["start"] = now
        if (state["start"] is not None and now - state["start"] >= seconds
                and len(times) >= 3) or step == total - 1:
            raise _BudgetSpent
        state["last"] = now

    model.on_step_start = on_step_start
    try:
        Trainer(model, drawn, tc, out_dir, eval_dataset=held_ds,
                config_record=record).fit(progress=False)
    except _BudgetSpent:
        pass
    finally:
        del model.on_step_start
    b = pcfg.train.batch_size
    med = 1.0 / statistics.median(times)
    return {
        "steps_per_s": round(med, 3), "steps_per_s_best": round(1.0 / min(times), 3),
        "samples_per_s": round(b * med, 2), "batch_size": b, "steps_timed": len(times),
        "tokens": {"anchor": mcfg.n_anchor, "future": mcfg.n_future, "action": mcfg.horizon},
        "mask_variant": pcfg.mot.mask_variant, "threads": torch.get_num_threads(),
    }


def bench_train_throughput(args) -> dict:
    """Benchmark entry point (``leapbot bench train-throughput --scale small --json``)."""
    scale = timed_scale(args)
    seconds = getattr(args, "seconds", None) or (3.0 if scale == "toy" else 10.0)
    threads = int(os.environ.get("LEAPBOT_BENCH_THREADS", "1"))
    latents = getattr(args, "latents", None) or os.environ.get("LEAPBOT_BENCH_LATENTS") or None
    overrides = getattr(args, "overrides", None) or {}
    out = {"bench": "train-throughput", "scale": scale,
           **measure(scale, seconds, threads=threads, latents=latents, overrides=overrides)}
    if overrides:
        out["overrides"] = overrides
    out["note"] = ("steps_per_s = optimiser steps/s of the policy stage's Trainer step (data "
                   "loading included)")
    log.info("train-throughput bench: %s", json.dumps(out))
    return out
