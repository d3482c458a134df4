"""``leapbot bench inference``: cached inference against joint denoising of both streams.

Same model, same Euler steps, batch 1, the two paths alternating until the time budget is
spent: cached = ``build_semantic_cache`` + action-only steps (``sample_actions``), joint = full
joint forwards over [anchor; future; action] (``sample_joint``). Figures: median latencies
(``ratio``), minima (``ratio_best``) and median thread CPU time (``ratio_cpu``).
``ideal_ratio`` is the token-count prediction ``(n_anchor + steps * n_a) / (steps * (n_anchor +
n_future + n_a))``; ``ideal_ratio_flops`` also counts attention FLOPs. Single-threaded unless
``LEAPBOT_BENCH_THREADS``.
"""

from __future__ import annotations

import logging
import os
import statistics
import time

import torch

from leapbot_lite.bench import timed_scale, torch_threads
from leapbot_lite.config import seed_everything
from leapbot_lite.mot.cache import (
    CachedActionStream,
    build_semantic_cache,
    sample_actions,
    sample_joint,
)
from leapbot_lite.mot.config import MoTConfig
from leapbot_lite.mot.model import WorldActionMoT, count_parameters
from leapbot_lite.mot.synthetic import synthetic_inputs

log = logging.getLogger(__name__)


def ideal_ratios(cfg: MoTConfig, steps: int) -> dict[str, float]:
    """Predicted cost ratio cached / joint from token counts, and from a FLOP model."""
    n_o, n_f, n_a, n_c = cfg.n_anchor, cfg.n_future, cfg.horizon, cfg.n_context
    tokens = (n_o + steps * n_a) / (steps * (n_o + n_f + n_a))
    d, inner = cfg.d_model, cfg.inner_dim
    hidden = round(cfg.mlp_ratio * d)
    per_token = 2 * (3 * d * inner + 3 * inner * d + 2 * d * hidden)  # qkv, o, cross q/o, ffn

    def attn(n_q: int, n_k: int) -> int:  # QK^T and AV, plus cross-attention to n_c tokens
        return 4 * n_q * (n_k + n_c) * inner

    ctx_kv = 2 * n_c * d * 2 * inner  # one stream's cross K/V of the context
    # joint step: both streams' tokens, masked dense attention over all S keys, both ctx K/V
    S = n_o + n_f + n_a
    joint = steps * (S * per_token + attn(S, S) + 2 * ctx_kv)
    cached = (n_o * per_token + attn(n_o, n_o) + 2 * ctx_kv
              + steps * (n_a * per_token + attn(n_a, n_o + n_a)))
    return {"ideal_ratio": tokens, "ideal_ratio_flops": cached / joint}


def measure(cfg: MoTConfig, seconds: float = 4.0, seed: int = 0, threads: int = 1) -> dict:
    """Median per-chunk latency (ms) of cached vs joint inference, alternating, same model,
    on ``threads`` intra-op threads."""
    with torch_threads(threads):
        return _measure(cfg, seconds, seed)


def _measure(cfg: MoTConfig, seconds: float, seed: int) -> dict:
    seed_everything(seed)
    model = WorldActionMoT(cfg).eval()
    batch = synthetic_inputs(cfg, batch=1, seed=seed)
    z_obs, context = batch["z_obs"], batch["context"]
    g = torch.Generator().manual_seed(seed + 1)
    noise = torch.randn(1, cfg.horizon, cfg.action_dim, generator=g)
    noise_z = torch.randn(z_obs.shape, generator=g)
    steps = cfg.euler_steps

    def cached() -> None:
        cache = build_semantic_cache(model, z_obs, context)
        sample_actions(model, z_obs, context, steps=steps, cache=cache, noise=noise)

    def joint() -> None:
        sample_joint(model, z_obs, context, steps=steps, noise=noise, noise_z=noise_z)

    times: dict[str, list[float]] = {"cached": [], "joint": []}
    cpu: dict[str, list[float]] = {"cached": [], "joint": []}
    with torch.inference_mode():
        for fn in (cached, joint, cached, joint):  # warm-up
            fn()
        start = time.perf_counter()
        while time.perf_counter() - start < seconds or len(times["joint"]) < 3:
            for name, fn in (("cached", cached), ("joint", joint)):
                t0, c0 = time.perf_counter(), time.thread_time()
                fn()
                times[name].append(time.perf_counter() - t0)
                cpu[name].append(time.thread_time() - c0)
        parts = step_timings(model, z_obs, context, noise, noise_z)
    ms = {k: 1000 * statistics.median(v) for k, v in times.items()}
    best = {k: 1000 * min(v) for k, v in times.items()}
    cpu_ms = {k: 1000 * statistics.median(v) for k, v in cpu.items()}
    return {
        "cached_ms": round(ms["cached"], 3),
        "joint_ms": round(ms["joint"], 3),
        "ratio": round(ms["cached"] / ms["joint"], 4),
        "ratio_best": round(best["cached"] / best["joint"], 4),
        "cached_cpu_ms": round(cpu_ms["cached"], 3),
        "joint_cpu_ms": round(cpu_ms["joint"], 3),
        "ratio_cpu": round(cpu_ms["cached"] / cpu_ms["joint"], 4),
        **{k: round(v, 4) for k, v in ideal_ratios(cfg, steps).items()},
        **parts,
        "euler_steps": steps,
        "repeats": len(times["joint"]),
        "tokens": {"anchor": cfg.n_anchor, "future": cfg.n_future, "action": cfg.horizon,
                   "context": cfg.n_context},
        "params": count_parameters(model),
        "threads": torch.get_num_threads(),
    }


def step_timings(model, z_obs, context, noise=None, noise_z=None, reps: int = 7) -> dict:
    """Best-of-``reps`` ms of the cache build, one action-only step (against one chunk's
    stream, built once) and one joint forward, on the current threads (noise: zeros if None);
    ``ratio_from_parts`` = (build + steps * step) / (steps * joint)."""
    cfg = model.cfg
    if noise is None:
        noise = torch.zeros(z_obs.shape[0], cfg.horizon, cfg.action_dim)
    if noise_z is None:
        noise_z = torch.zeros_like(z_obs)
    t = torch.full((z_obs.shape[0],), 0.5)
    cache = build_semantic_cache(model, z_obs, context)

    def best(fn) -> float:
        ts = []
        for _ in range(reps):
            t0 = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t0)
        return 1000 * min(ts)

    build = best(lambda: build_semantic_cache(model, z_obs, context))
    stream = CachedActionStream(model, cache)  # one chunk's buffers, as sample_actions has
    step = best(lambda: stream.velocity(noise, t))
    joint = best(lambda: model(z_obs, noise_z, noise, t, t, context))
    steps = cfg.euler_steps
    return {"cache_build_ms": round(build, 3), "action_step_ms": round(step, 3),
            "joint_step_ms": round(joint, 3),
            "ratio_from_parts": round((build + steps * step) / (steps * joint), 4),
            "action_step_token_share": round(cfg.horizon / (cfg.n_anchor + cfg.n_future
                                                            + cfg.horizon), 4)}


def bench_inference(args) -> dict:
    """Benchmark entry point (``leapbot bench inference --scale small --json``)."""
    scale = timed_scale(args)
    seconds = getattr(args, "seconds", None) or (2.0 if scale == "toy" else 6.0)
    cfg = MoTConfig.preset(scale)
    out = {"bench": "inference", "scale": scale, "mask_variant": cfg.mask_variant,
           **measure(cfg, seconds, threads=int(os.environ.get("LEAPBOT_BENCH_THREADS", "1")))}
    above = out["ratio"] > out["ideal_ratio"]
    out["note"] = ("ratio = cached / joint per-chunk latency (ratio_cpu: thread CPU time, immune "
                   "to preemption on a shared machine); " + (
                       "above ideal_ratio: an action-only step costs more than its token share "
                       "of a joint step (action_step_ms / joint_step_ms against "
                       "action_step_token_share), its ~200 small kernel calls run far below "
                       "peak rate" if above else
                       "below ideal_ratio: a joint step also pays attention over all its tokens "
                       "and both streams' context cross-attention, which the token count does "
                       "not see (ideal_ratio_flops counts them)"))
    log.info("inference bench: %s", out)
    return out
