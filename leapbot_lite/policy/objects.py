"""Auxiliary object-position loss for Stage III (not in the paper).

A head on the action stream's last hidden states ``H_a (b, H, d)`` regresses the named fruit's
and container's table xy at the window's step, read from the demos' ``qpos`` (privileged state,
a training target only; the head is unused at inference):

    o_hat = W LN(mean_h H_a[:, h])                      (b, 4), units of ``OBJ_SCALE`` metres
    L_object = || o_hat - o / OBJ_SCALE ||^2            o = (x_fruit, y_fruit, x_cont, y_cont)
    L_train += lambda_obj L_object                      (``PolicyConfig.lambda_obj``, 0 = off)

``PolicyConfig.obj_t1_windows`` / ``obj_t1_alternatives`` add the loss read at flow time t = 1
(:func:`object_loss_at_t1`), where only the scene can place the objects;
:func:`first_frame_error` reads the head there as a diagnostic.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.utils.data import default_collate

from leapbot_lite.config import check

OBJ_SCALE = 0.1  # metres per target unit: table xy spans ~ +-0.4 m -> ~ +-4 units
OBJ_DIM = 4      # named fruit xy, named container xy


def named_objects(instruction: str, fruits, containers) -> tuple[str, str]:
    """The fruit and the container an instruction names ("put the red apple in the basket")."""
    text = f" {instruction} "
    f = [n for n in fruits if f" {n} " in text]
    c = [n for n in containers if f" {n} " in text]
    check(len(f) == 1 and len(c) == 1, "instruction", "exactly one fruit and one container name",
          instruction)
    return f[0], c[0]


def object_positions(demos_dir, episode: torch.Tensor, step: torch.Tensor,
                     instruction_id: torch.Tensor, instructions: list[str]) -> torch.Tensor:
    """``(M, 4)`` xy (m) of each window's named fruit and container at step ``step (M,)`` of
    demo ``episode (M,)``, from the recorded ``qpos``."""
    from leapbot_lite.data.episodes import episode_filename, read_episode
    from leapbot_lite.data.stages import recorded_world
    from leapbot_lite.sim import make_env

    cfg = recorded_world(demos_dir)
    env = make_env(cfg)
    qadr = dict(env.free_qadr)
    env.close()
    # qpos columns (x, y of the fruit, x, y of the container) per instruction id: (U, 4)
    cols = np.array([[qadr[f], qadr[f] + 1, qadr[c], qadr[c] + 1]
                     for f, c in (named_objects(t, cfg.fruits, cfg.containers)
                                  for t in instructions)])
    out = torch.zeros(len(episode), OBJ_DIM)
    for e in torch.unique(episode).tolist():
        rows = torch.nonzero(episode == e).flatten()
        qpos = read_episode(Path(demos_dir) / episode_filename(e), keys=("qpos",))["qpos"]
        s = step[rows].numpy()
        bad = (s < 0) | (s >= len(qpos))
        check(not bad.any(), f"step of window {int(rows[bad.argmax()])}",
              f"in [0, {len(qpos)})", int(s[bad.argmax()]))
        c = cols[instruction_id[rows].numpy()]                      # (n, 4)
        out[rows] = torch.as_tensor(qpos[s[:, None], c], dtype=torch.float32)
    return out


class ObjectHead(nn.Module):
    """``H_a (b, H, d)`` -> ``o_hat (b, 4)`` in units of ``OBJ_SCALE`` m (module docstring)."""

    def __init__(self, d: int):
        super().__init__()
        self.norm = nn.LayerNorm(d)
        self.out = nn.Linear(d, OBJ_DIM)

    def forward(self, h_a: torch.Tensor) -> torch.Tensor:
        return self.out(self.norm(h_a.mean(1)))


def object_loss(head: ObjectHead, h_a: torch.Tensor, target_m: torch.Tensor):
    """``(L_object, {"object": float, "object_fruit_m": median fruit-xy error in m})``."""
    check(tuple(target_m.shape) == (h_a.shape[0], OBJ_DIM), "obj_xy",
          f"shape ({h_a.shape[0]}, {OBJ_DIM})", tuple(target_m.shape))
    return _loss_terms(head(h_a), target_m)


def _loss_terms(pred: torch.Tensor, target_m: torch.Tensor):
    loss = (pred - target_m.to(pred.dtype) / OBJ_SCALE).pow(2).mean()
    err = ((pred[:, :2].detach() * OBJ_SCALE - target_m[:, :2]).norm(dim=1).median())
    return loss, {"object": float(loss.detach()), "object_fruit_m": float(err)}


def hidden_at_t1(model, z_obs: torch.Tensor, ctx: dict,
                 generator: torch.Generator | None = None) -> torch.Tensor:
    """The action stream's last hidden states ``H_a (b, H, d)`` from the joint forward at flow
    time t = 1 (pure-noise actions and future latents): only the scene and the context shape
    them."""
    cfg, n = model.mot_cfg, z_obs.shape[0]
    a_t = torch.randn(n, cfg.horizon, cfg.action_dim, generator=generator)
    z_t = torch.randn(z_obs.shape, generator=generator)
    use_s = model.cfg.use_semantic and (model.cfg.lambda_s > 0 or model.cfg.lambda_f > 0)
    one = torch.ones(n)
    out = model.mot(z_obs.float(), z_t if use_s else None, a_t, one if use_s else None, one, ctx)
    return out["h_a"]


def _head_at_t1(model, z_obs: torch.Tensor, ctx: dict,
                generator: torch.Generator | None = None) -> torch.Tensor:
    """The object head's output ``(b, 4)`` on :func:`hidden_at_t1`."""
    check(model.obj_head is not None, "model.obj_head", "an object head (lambda_obj > 0)", None)
    return model.obj_head(hidden_at_t1(model, z_obs, ctx, generator))


@torch.no_grad()
def fruit_xy_at_t1(model, z_obs: torch.Tensor, ctx: dict,
                   generator: torch.Generator | None = None) -> torch.Tensor:
    """The object head's named-fruit xy (m), ``(b, 2)``, at flow time t = 1 (eval mode)."""
    was = model.training
    model.eval()
    xy = _head_at_t1(model, z_obs, ctx, generator)[:, :2] * OBJ_SCALE
    model.train(was)
    return xy


def object_loss_at_t1(model, batch: dict, ctx: dict, rows: torch.Tensor,
                      generator: torch.Generator | None = None):
    """``L_object`` of the windows ``rows (m,)`` of ``batch`` read at t = 1, as
    :func:`object_loss`. With ``obj_t1_alternatives`` > 0 each row's instruction is one of its
    ``alt_text`` (drawn from ``generator``), its target ``alt_obj_xy``."""
    sub = {k: v[rows] for k, v in ctx.items()}
    target = batch["obj_xy"][rows]
    if model.cfg.obj_t1_alternatives > 0:
        check("alt_obj_xy" in batch, "batch.alt_obj_xy", "alternative instructions when "
              "obj_t1_alternatives > 0 (LatentDataset.attach_objects)", sorted(batch))
        j = torch.randint(batch["alt_obj_xy"].shape[1], (len(rows),), generator=generator)
        alt = model.batch_context({"text": batch["alt_text"][rows, j],
                                   "text_mask": batch["alt_text_mask"][rows, j],
                                   "proprio": batch["proprio"][rows],
                                   **({"pixels": batch["pixels"][rows]} if "pixels" in batch
                                      else {})})
        sub = {**alt, "proprio": sub["proprio"]}  # the window's proprio as trained (dropout)
        target = batch["alt_obj_xy"][rows, j]
    pred = _head_at_t1(model, batch["z_obs"][rows], sub, generator)
    return _loss_terms(pred, target)


def first_frame_error(model, ds, seed: int = 0) -> dict:
    """Median named-fruit xy error (m) of :func:`fruit_xy_at_t1` on the step-0 windows of
    ``ds`` (objects attached): ``first_frame_fruit_m``, ``first_frame_windows``."""
    idx = torch.nonzero(ds.w["step"] == 0).flatten()
    check(len(idx) > 0 and "obj_xy" in ds.w, "ds", "step-0 windows with objects attached",
          f"{len(idx)} windows")
    b = default_collate([ds[int(i)] for i in idx])
    pred = fruit_xy_at_t1(model, b["z_obs"], model.batch_context(b),
                          torch.Generator().manual_seed(seed))
    err = (pred - b["obj_xy"][:, :2].to(pred.dtype)).norm(dim=1)
    return {"first_frame_fruit_m": float(err.median()), "first_frame_windows": len(idx)}
