"""One generic training loop for every stage (the trainer knows no model).

A model exposes ``loss(batch) -> (scalar loss, dict[str, float])`` and optionally the hooks
``on_step_start(step, total_steps)`` and ``after_optimizer_step(step, total_steps)`` (e.g. a
JEPA target EMA). The paper's recipe (appendix, training hyper-parameters): AdamW, cosine
schedule with linear warm-up, gradient clipping at 1.0, bf16 autocast (``"auto"``: on CUDA
devices that support it); plus weight EMA, gradient accumulation, evaluation, JSON-lines
metrics, atomic checkpoints with exact resume, and DDP under ``torchrun``. ``batch_size`` is
the global batch of one step, split into ``grad_accum`` micro-batches on each of the
``world_size`` processes. Every RNG state of every rank is checkpointed: a resumed run is
bit-identical on CPU.
"""

from __future__ import annotations

import contextlib
import copy
import json
import logging
import math
import random
import shutil
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from leapbot_lite.config import (
    EVAL_SEED_OFFSET,
    ConfigError,
    check,
    config_to_dict,
    diff_configs,
    seed_everything,
)
from leapbot_lite.engine import checkpoint as ckpt_io
from leapbot_lite.engine import distributed as D
from leapbot_lite.engine.optim import EMA, CosineSchedule, build_optimizer, trainable_parameters
from leapbot_lite.engine.sampler import StepSampler, shard
from leapbot_lite.engine.train_config import RESUME_IGNORED, TrainConfig, TrainResult
from leapbot_lite.io import atomic_write_bytes, atomic_write_json
from leapbot_lite.progress import progress as progress_bar

log = logging.getLogger(__name__)

# --------------------------------------------------------------------------- helpers


def resolve_device(name: str, info: D.DistInfo) -> torch.device:
    if name == "auto" and not torch.cuda.is_available():
        return torch.device("cpu")
    if name == "auto" or (name == "cuda" and info.enabled):
        return torch.device("cuda", info.local_rank)
    return torch.device(name)


def use_bf16(precision: str, device: torch.device) -> bool:
    if precision == "bf16":
        return True
    return precision == "auto" and device.type == "cuda" and torch.cuda.is_bf16_supported()


def to_device(batch: Any, device: torch.device) -> Any:
    if isinstance(batch, torch.Tensor):
        return batch.to(device, non_blocking=True)
    if isinstance(batch, dict):
        return {k: to_device(v, device) for k, v in batch.items()}
    if isinstance(batch, (list, tuple)):
        return type(batch)(to_device(v, device) for v in batch)
    return batch


def rng_state() -> dict:
    """Every global RNG state as weights_only-loadable containers."""
    np_state = np.random.get_state()
    py_state = random.getstate()
    return {
        "torch": torch.get_rng_state(),
        "cuda": list(torch.cuda.get_rng_state_all()) if torch.cuda.is_available() else [],
        "numpy": {"name": np_state[0], "keys": torch.from_numpy(np_state[1].astype(np.int64)),
                  "pos": int(np_state[2]), "has_gauss": int(np_state[3]),
                  "gauss": float(np_state[4])},
        "python": {"version": py_state[0], "state": list(py_state[1]), "gauss": py_state[2]},
    }


def set_rng_state(state: dict) -> None:
    torch.set_rng_state(state["torch"])
    if torch.cuda.is_available() and state["cuda"]:
        torch.cuda.set_rng_state_all(state["cuda"][: torch.cuda.device_count()])
    n = state["numpy"]
    np.random.set_state((n["name"], n["keys"].numpy().astype(np.uint32), n["pos"],
                         n["has_gauss"], n["gauss"]))
    p = state["python"]
    random.setstate((p["version"], tuple(p["state"]), p["gauss"]))


def _resumable(train: dict) -> dict:
    return {k: v for k, v in train.items() if k not in RESUME_IGNORED}


def _as_float_tensor(v: Any, device: torch.device) -> torch.Tensor:
    if isinstance(v, torch.Tensor):
        return v.detach().float().reshape(()).to(device)
    return torch.tensor(float(v), device=device)


def read_metrics(path: Path, max_step: int | None = None) -> list[dict]:
    """Lines of a ``metrics.jsonl`` (up to ``max_step``); a torn last line is ignored."""
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue
        if max_step is None or rec.get("step", 0) <= max_step:
            out.append(rec)
    return out


def _micro_batches(sampler: StepSampler, steps: int, n_micro: int, info: D.DistInfo):
    """Batch sampler: this rank's micro-batch index lists for ``steps`` optimiser steps."""
    for _ in range(steps):
        indices = sampler.next_batch()
        for a in range(n_micro):
            yield shard(indices, a, n_micro, info.rank, info.world_size)


# --------------------------------------------------------------------------- trainer


class Trainer:
    """``Trainer(model, train_dataset, cfg, out_dir, ...).fit(resume) -> TrainResult``.

    Writes ``out_dir/metrics.jsonl`` (one JSON object per logged step), ``checkpoints/``,
    ``config.json`` and the final ``model.safetensors`` (+ ``ema.safetensors``). Items are
    combined by ``collate_fn`` (default ``default_collate``); ``config_record`` (the stage
    config) is stored with every checkpoint and compared on resume; ``on_log(out_dir, record)``
    is called for every logged step on rank 0.
    """

    def __init__(self, model: nn.Module, train_dataset, cfg: TrainConfig, out_dir,
                 eval_dataset=None, collate_fn: Callable | None = None,
                 config_record: dict | None = None,
                 on_log: Callable[[Path, dict], None] | None = None):
        check(isinstance(cfg, TrainConfig), "cfg", "a TrainConfig", type(cfg).__name__)
        check(callable(getattr(model, "loss", None)), "model", "an nn.Module with .loss(batch)",
              type(model).__name__)
        check(hasattr(train_dataset, "__len__") and hasattr(train_dataset, "__getitem__"),
              "train_dataset", "a map-style dataset (__len__, __getitem__)",
              type(train_dataset).__name__)
        self.model, self.train_dataset, self.cfg = model, train_dataset, cfg
        self.eval_dataset, self.out_dir = eval_dataset, Path(out_dir)
        if collate_fn is None:
            from torch.utils.data import default_collate as collate_fn
        self.collate_fn = collate_fn
        self.config_record = config_to_dict(config_record or {})
        self.ckpt_dir = self.out_dir / "checkpoints"
        self.metrics_path = self.out_dir / "metrics.jsonl"
        self.on_log = on_log

    # ------------------------------------------------------------------ records

    def run_record(self) -> dict:
        """What a checkpoint must agree with to be resumed (JSON-normalised)."""
        record = {"train": _resumable(config_to_dict(self.cfg)), "model": self.config_record}
        return json.loads(json.dumps(record, default=str))

    def _check_record(self, saved: dict, path: Path) -> None:
        saved = {**saved, "train": _resumable(saved.get("train", {}))}
        diffs = diff_configs(saved, self.run_record())
        if diffs:
            raise ConfigError(f"{path}: config does not match this run (checkpoint != current): "
                              f"{'; '.join(diffs)} - use the same settings or start without resume")

    # ------------------------------------------------------------------ pieces

    def _batch(self, ds, indices: list[int], device: torch.device):
        return to_device(self.collate_fn([ds[i] for i in indices]), device)

    @torch.no_grad()
    def evaluate(self, info: D.DistInfo, device: torch.device, bf16: bool) -> dict:
        """Mean of every loss metric over ``eval_dataset`` (weighted by batch size), under a
        fixed seed (``seed + EVAL_SEED_OFFSET``) in a forked RNG: training is not perturbed."""
        ds, bs = self.eval_dataset, self.cfg.eval_batch_size or self.cfg.batch_size
        mine = list(range(info.rank, len(ds), info.world_size))
        was = self.model.training
        self.model.eval()
        sums: dict[str, torch.Tensor] = {}
        count = torch.zeros((), device=device)
        devices = [device.index or 0] if device.type == "cuda" else []
        with torch.random.fork_rng(devices=devices):
            torch.manual_seed(self.cfg.seed + EVAL_SEED_OFFSET + info.rank)
            for start in range(0, len(mine), bs):
                idx = mine[start : start + bs]
                batch = self._batch(ds, idx, device)
                with torch.autocast(device.type, dtype=torch.bfloat16, enabled=bf16):
                    loss, metrics = self.model.loss(batch)
                for k, v in {**metrics, "loss": loss}.items():
                    sums[k] = sums.get(k, 0) + _as_float_tensor(v, device) * len(idx)
                count += len(idx)
        self.model.train(was)
        # a rank may have seen no eval item (tiny eval set): agree on the keys before reducing
        keys = sorted(set().union(*D.all_gather_objects(sorted(sums), info)))
        zero = torch.zeros((), device=device)
        vec = torch.stack([sums.get(k, zero) for k in keys] + [count])
        vec = D.all_reduce_sum(vec, info).tolist()
        return {f"eval/{k}": vec[i] / max(vec[-1], 1.0) for i, k in enumerate(keys)}

    def _loader(self, sampler: StepSampler, start: int, info: D.DistInfo, device: torch.device):
        """With ``num_workers > 0``: an iterator of this rank's micro-batches from step ``start``.

        The indices come from a copy of the sampler (the in-process order) and the worker seeds
        from the DataLoader's own generator (the global RNG stream is untouched); resume is exact
        when ``dataset[i]`` is deterministic.
        """
        if self.cfg.num_workers == 0:
            return None
        from torch.utils.data import DataLoader

        plan = _micro_batches(copy.deepcopy(sampler), self.cfg.steps - start, self.cfg.grad_accum,
                              info)
        g = torch.Generator().manual_seed(self.cfg.seed + 1 + start)
        return iter(DataLoader(self.train_dataset, batch_sampler=plan,
                               num_workers=self.cfg.num_workers, collate_fn=self.collate_fn,
                               pin_memory=device.type == "cuda", generator=g))

    def _save(self, step: int, optimizer, schedule, sampler, ema, info, last_loss: float) -> None:
        rngs = D.all_gather_objects(rng_state(), info)
        if info.is_main:
            state = {"config": self.run_record(), "optimizer": optimizer.state_dict(),
                     "schedule": schedule.state_dict(), "sampler": sampler.state_dict(),
                     "rng": rngs, "world_size": info.world_size, "last_loss": float(last_loss)}
            path = ckpt_io.save_checkpoint(self.ckpt_dir, step, self.model.state_dict(), state,
                                           ema.state_dict() if ema else None, self.cfg.keep_last)
            log.info("checkpoint %s", path)
        D.barrier(info)

    def _prepare_out_dir(self, resume: bool, info: D.DistInfo):
        """Resumed runs pick the newest checkpoint (checked against this run before anything in
        ``out_dir`` is written); fresh runs clear old checkpoints and metrics."""
        ckpt = None
        if resume:
            latest = ckpt_io.latest_checkpoint(self.ckpt_dir)
            if latest is not None:
                ckpt = ckpt_io.load_checkpoint(latest)
                self._check_record(ckpt["state"]["config"], latest / "state.pt")
            else:
                log.info("resume requested but no checkpoint in %s: starting fresh", self.ckpt_dir)
        if info.is_main:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            ckpt_io.remove_temporaries(self.ckpt_dir)
            if ckpt is None:
                for old in ckpt_io.list_checkpoints(self.ckpt_dir):
                    log.warning("fresh run: removing old checkpoint %s", old)
                    shutil.rmtree(old)
                self.metrics_path.unlink(missing_ok=True)
            atomic_write_json(self.out_dir / "config.json", self.run_record())
        D.barrier(info)
        return ckpt

    # ------------------------------------------------------------------ main loop

    def fit(self, resume: bool = False, progress: bool = True) -> TrainResult:
        cfg, model = self.cfg, self.model
        cuda = cfg.device.startswith("cuda") or (cfg.device == "auto" and torch.cuda.is_available())
        info = D.init_distributed("cuda" if cuda else "cpu")
        check(cfg.batch_size % (cfg.grad_accum * info.world_size) == 0, "batch_size",
              f"a multiple of grad_accum * world_size = {cfg.grad_accum * info.world_size}",
              cfg.batch_size)
        device = resolve_device(cfg.device, info)
        bf16 = use_bf16(cfg.precision, device)
        model.to(device)
        model.train()
        optimizer = build_optimizer(model, cfg.lr, cfg.weight_decay, cfg.betas)
        schedule = CosineSchedule(optimizer, cfg.lr, cfg.steps, cfg.warmup_steps, cfg.min_lr_ratio)
        sampler = StepSampler(len(self.train_dataset), cfg.batch_size, cfg.seed, cfg.shuffle)
        ema = EMA(model, cfg.ema_decay) if cfg.ema_decay else None
        params = [p for _, p in trainable_parameters(model)]

        ckpt = self._prepare_out_dir(resume, info)
        start, last_loss = 0, float("nan")
        if ckpt is not None:
            st = ckpt["state"]
            ckpt_io.restore_model(model, ckpt)
            optimizer.load_state_dict(st["optimizer"])
            schedule.load_state_dict(st["schedule"])
            sampler.load_state_dict(st["sampler"])
            if ema is not None:
                check(ckpt["ema"] is not None, "ema_decay", "an EMA state in the checkpoint", None)
                ema.load_state_dict(ckpt["ema"])  # copied onto the shadow's device
            rngs = st["rng"]
            if len(rngs) != info.world_size:
                log.warning("checkpoint from %d processes resumed on %d: RNG streams re-seeded",
                            len(rngs), info.world_size)
                seed_everything(cfg.seed + info.rank + 7919 * ckpt["step"])
            else:
                set_rng_state(rngs[info.rank])
            start, last_loss = ckpt["step"], st["last_loss"]
            log.info("resumed from %s at step %d", ckpt["path"], start)
        else:
            seed_everything(cfg.seed + info.rank)
        history = read_metrics(self.metrics_path, start) if start else []
        if info.is_main and self.metrics_path.exists():  # drop lines logged after the checkpoint
            atomic_write_bytes(self.metrics_path,
                               "".join(json.dumps(h) + "\n" for h in history).encode())

        module = D.wrap_ddp(model, info, device, cfg.find_unused_parameters)
        loader = self._loader(sampler, start, info, device)
        total, n_micro = cfg.steps, cfg.grad_accum
        bar = progress_bar(total=total, initial=start, desc=f"train {self.out_dir.name}",
                           enable=progress and info.is_main)
        t0 = time.perf_counter()
        try:
            for step in range(start, total):
                lr = schedule.apply(step)
                if hasattr(model, "on_step_start"):
                    model.on_step_start(step, total)
                indices = sampler.next_batch()
                optimizer.zero_grad(set_to_none=True)
                sums: dict[str, torch.Tensor] = {}
                for a in range(n_micro):
                    if loader is not None:
                        batch = to_device(next(loader), device)
                    else:
                        idx = shard(indices, a, n_micro, info.rank, info.world_size)
                        batch = self._batch(self.train_dataset, idx, device)
                    last = not info.enabled or a == n_micro - 1
                    with contextlib.nullcontext() if last else module.no_sync():
                        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=bf16):
                            loss, metrics = module(batch)
                        (loss / n_micro).backward()
                    for k, v in {**metrics, "loss": loss}.items():
                        sums[k] = sums.get(k, 0) + _as_float_tensor(v, device) / n_micro
                max_norm = cfg.grad_clip if cfg.grad_clip is not None else float("inf")
                grad_norm = torch.nn.utils.clip_grad_norm_(params, max_norm)
                optimizer.step()
                if ema is not None:
                    ema.update(model)
                if hasattr(model, "after_optimizer_step"):
                    model.after_optimizer_step(step, total)
                done = step + 1
                is_last = done == total
                do_eval = self.eval_dataset is not None and (
                    is_last or (cfg.eval_every and done % cfg.eval_every == 0)
                )
                if is_last or done % cfg.log_every == 0 or do_eval:
                    keys = sorted(sums)
                    vals = D.all_reduce_mean(torch.stack([sums[k] for k in keys]), info).tolist()
                    rec = {"step": done, **dict(zip(keys, vals)), "lr": lr,
                           "grad_norm": float(grad_norm), "epoch": sampler.epoch,
                           "wall_s": round(time.perf_counter() - t0, 3)}
                    last_loss = rec["loss"]
                    if not math.isfinite(last_loss):
                        raise FloatingPointError(
                            f"loss is {last_loss} at step {done} ({self.out_dir})"
                        )
                    if do_eval:
                        rec.update(self.evaluate(info, device, bf16))
                    history.append(rec)
                    if info.is_main:
                        with open(self.metrics_path, "a") as f:
                            f.write(json.dumps(rec) + "\n")
                        if self.on_log is not None:
                            self.on_log(self.out_dir, rec)
                    bar.set_postfix(loss=f"{last_loss:.4g}", lr=f"{lr:.2e}")
                bar.update(1)
                if is_last or (cfg.ckpt_every and done % cfg.ckpt_every == 0):
                    self._save(done, optimizer, schedule, sampler, ema, info, last_loss)
        finally:
            bar.close()
        if info.is_main:
            ckpt_io.save_model_weights(model, self.out_dir / "model.safetensors", step=str(total))
            if ema is not None:
                ckpt_io.save_weights(self.out_dir / "ema.safetensors", ema.state_dict(),
                                     step=str(total))
        D.barrier(info)
        evals = [{k: v for k, v in h.items() if k.startswith("eval/")} for h in history]
        evals = [e for e in evals if e]
        return TrainResult(total, float(last_loss), history, model, evals[-1] if evals else None)
