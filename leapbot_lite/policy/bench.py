"""``leapbot bench train-throughput``: samples/s of the Stage III training step, joint masked
attention against the factorised form (:mod:`leapbot_lite.policy.attention`), same run.

One training step = ``WorldActionModel.loss`` (the mot's flow-matching loss over anchor,
future and action tokens) + backward + AdamW step, on synthetic latents of the scale's MoT
preset (``mot.synthetic``) at the policy preset's batch size. The two forms alternate step
by step on **the same model and weights** until the time budget is spent; figures are
medians (``ratio`` = factorised / joint samples/s; ``ratio_best`` from the fastest steps, the
least disturbed by other processes on a shared machine). Before timing, the two forms are
checked to agree on a jittered copy (``max_abs_diff_loss``, ``max_abs_diff_grad``).

``attention_score_ratio`` is the fraction of attention scores the factorised form computes,
``(n_s^2 + n_a (n_s + n_a)) / (n_s + n_a)^2``: attention is only part of a step, so the
whole-step gain is smaller; the other gain is that the action attention needs no mask under
the ``paper`` variant. Single-threaded by default (as ``bench inference``; 2-thread OpenMP
runs stall on a shared 2-core machine); ``LEAPBOT_BENCH_THREADS`` overrides.
"""

from __future__ import annotations

import copy
import dataclasses
import logging
import os
import statistics
import time

import torch

from leapbot_lite.config import ConfigError, get_scale, seed_everything
from leapbot_lite.policy.attention import use_factorised, use_joint
from leapbot_lite.policy.model import PolicyConfig, WorldActionModel

log = logging.getLogger(__name__)


def synthetic_batch(mot_cfg, batch: int, seed: int = 0) -> dict:
    """A latent-dataset-shaped batch (see ``WorldActionModel``) from ``mot.synthetic``, with
    random object targets ``obj_xy (b, 4)`` for the presets' object loss."""
    from leapbot_lite.mot.synthetic import synthetic_inputs

    x = synthetic_inputs(mot_cfg, batch=batch, seed=seed)
    ctx = x.pop("context")
    g = torch.Generator().manual_seed(seed + 7)  # object targets (policy.objects), in metres
    obj = 0.3 * torch.rand(batch, 4, generator=g) - 0.15
    return {**x, "proprio": ctx["proprio"], "text": ctx["text"], "text_mask": ctx["text_mask"],
            "obj_xy": obj}


def check_equivalence(model: WorldActionModel, batch: dict, seed: int = 0) -> dict:
    """Loss and every gradient of the joint vs factorised form on a jittered copy of ``model``."""
    from leapbot_lite.mot.model import jitter_parameters_

    m = copy.deepcopy(model)
    jitter_parameters_(m.mot, std=0.05, seed=seed)
    out = {}
    for form, switch in (("joint", use_joint), ("factorised", use_factorised)):
        switch(m.mot)
        m.zero_grad(set_to_none=True)
        loss, _ = m.loss(batch, generator=torch.Generator().manual_seed(seed))
        loss.backward()
        out[form] = (loss.detach(), [p.grad.clone() for p in m.parameters() if p.grad is not None])
    use_joint(m.mot)
    (lj, gj), (lf, gf) = out["joint"], out["factorised"]
    return {"max_abs_diff_loss": float((lj - lf).abs()),
            "max_abs_diff_grad": max(float((a - b).abs().max()) for a, b in zip(gj, gf))}


def measure(scale: str, seconds: float, seed: int = 0, threads: int = 1,
            mask_variant: str | None = None) -> dict:
    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        return _measure(scale, seconds, seed, mask_variant)
    finally:
        torch.set_num_threads(previous)


def _measure(scale: str, seconds: float, seed: int, mask_variant: str | None) -> dict:
    seed_everything(seed)
    pcfg = PolicyConfig.preset(scale)
    if mask_variant:
        pcfg.mot = dataclasses.replace(pcfg.mot, mask_variant=mask_variant)
    mcfg = pcfg.mot
    model = WorldActionModel(pcfg, mcfg)
    batch = synthetic_batch(mcfg, pcfg.train.batch_size, seed)
    equiv = check_equivalence(model, synthetic_batch(mcfg, 4, seed + 1), seed)
    opt = torch.optim.AdamW(model.parameters(), lr=pcfg.train.lr,
                            weight_decay=pcfg.train.weight_decay)
    g = torch.Generator().manual_seed(seed + 2)

    def step() -> None:
        loss, _ = model.loss(batch, generator=g)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    forms = (("joint", use_joint), ("factorised", use_factorised))
    times: dict[str, list[float]] = {"joint": [], "factorised": []}
    for _, switch in forms + forms:  # warm-up
        switch(model.mot)
        step()
    start = time.perf_counter()
    while time.perf_counter() - start < seconds or len(times["factorised"]) < 3:
        for name, switch in forms:
            switch(model.mot)
            t0 = time.perf_counter()
            step()
            times[name].append(time.perf_counter() - t0)
    use_joint(model.mot)
    b = pcfg.train.batch_size
    med = {k: b / statistics.median(v) for k, v in times.items()}
    best = {k: b / min(v) for k, v in times.items()}
    n_s, n_a = mcfg.n_anchor + mcfg.n_future, mcfg.horizon
    return {
        "joint_samples_per_s": round(med["joint"], 2),
        "factorised_samples_per_s": round(med["factorised"], 2),
        "ratio": round(med["factorised"] / med["joint"], 4),
        "ratio_best": round(best["factorised"] / best["joint"], 4),
        "attention_score_ratio": round((n_s ** 2 + n_a * (n_s + n_a)) / (n_s + n_a) ** 2, 4),
        **{k: float(f"{v:.3g}") for k, v in equiv.items()},
        "batch_size": b, "steps_timed": len(times["factorised"]),
        "tokens": {"anchor": mcfg.n_anchor, "future": mcfg.n_future, "action": n_a},
        "mask_variant": pcfg.mot.mask_variant, "threads": torch.get_num_threads(),
    }


def bench_train_throughput(args) -> dict:
    """Benchmark entry point (``leapbot bench train-throughput --scale small --json``)."""
    scale = get_scale(getattr(args, "scale", None))
    if scale == "paper":
        raise ConfigError("scale: expected toy or small for a timed run (the paper preset is "
                          "only instantiated on the meta device), got 'paper'")
    seconds = getattr(args, "seconds", None) or (3.0 if scale == "toy" else 10.0)
    threads = int(os.environ.get("LEAPBOT_BENCH_THREADS", "1"))
    out = {"bench": "train-throughput", "scale": scale, **measure(scale, seconds, threads=threads)}
    out["note"] = ("ratio = factorised / joint training samples/s (same model, alternating "
                   "steps); > 1 means the factorised form is faster")
    log.info("train-throughput bench: %s", out)
    return out
