"""Flow matching for the world-action model: interpolant, shifted schedulers, loss, Euler sampler.

Time convention (appendix "Flow-Matching Objectives"): **t = 1 is noise, t = 0 is data**,
``x_t = (1 - t) x + t eps``, and the model regresses the velocity ``u = eps - x``; sampling
integrates ``dx/dt = u`` from t = 1 down to 0. The timestep shift ``s u / (1 + (s - 1) u)`` is
applied once, in ``FlowScheduler`` (``sample`` for training, ``grid`` for inference). z and a
have independent schedulers (appendix "Training Objectives").
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from leapbot_lite.config import check


def shift_time(u: torch.Tensor, s: float) -> torch.Tensor:
    """t' = s u / (1 + (s - 1) u): u in [0, 1] -> t' in [0, 1] (s > 1 pushes toward noise)."""
    return s * u / (1 + (s - 1) * u)


@dataclass(frozen=True)
class FlowScheduler:
    """One modality's noise schedule: shifted training times and the shifted inference grid."""

    shift: float = 5.0

    def __post_init__(self) -> None:
        check(self.shift > 0, "shift", "> 0", self.shift)

    def sample(self, n: int, generator: torch.Generator | None = None,
               device: torch.device | str = "cpu") -> torch.Tensor:
        """Training times (n,): u ~ U(0, 1), then the shift (the only training-time shift)."""
        u = torch.rand(n, generator=generator, device=_gen_device(generator))
        return shift_time(u, self.shift).to(device)

    def grid(self, steps: int, device: torch.device | str = "cpu") -> torch.Tensor:
        """Inference times (steps + 1,) from 1 to 0: shifted linspace (the only inference shift)."""
        check(isinstance(steps, int) and steps >= 1, "steps", "a positive int", steps)
        return shift_time(torch.linspace(1.0, 0.0, steps + 1, dtype=torch.float64),
                          self.shift).float().to(device)


def _gen_device(generator: torch.Generator | None) -> torch.device:
    return generator.device if generator is not None else torch.device("cpu")


def randn_like(x: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
    """Gaussian noise shaped like x, drawn from ``generator`` (on its device), moved to x's."""
    eps = torch.randn(x.shape, generator=generator, device=_gen_device(generator))
    return eps.to(x.device, x.dtype)


def interpolate(x: torch.Tensor, eps: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """x_t = (1 - t) x + t eps, with t (b,) broadcast over the trailing dims of x (b, ...)."""
    t = t.reshape(-1, *([1] * (x.ndim - 1))).to(x.dtype)
    return (1 - t) * x + t * eps


def velocity_target(x: torch.Tensor, eps: torch.Tensor) -> torch.Tensor:
    """u = eps - x (constant along the straight path from x to eps)."""
    return eps - x


def euler_sample(velocity: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
                 x_init: torch.Tensor, grid: torch.Tensor) -> torch.Tensor:
    """Integrate dx/dt = velocity(x, t (b,)) from ``x_init`` along ``grid`` (1 to 0) with
    Euler steps ``x <- x + (t_{k+1} - t_k) v``."""
    x = x_init
    b = x.shape[0]
    for k in range(len(grid) - 1):
        t = grid[k].expand(b)
        x = x + (grid[k + 1] - grid[k]).to(x.dtype) * velocity(x, t)
    return x


def layer_norm(x: torch.Tensor) -> torch.Tensor:
    """LN over the latent width (no affine), as in L_future's LN(.)."""
    return F.layer_norm(x, x.shape[-1:])


def world_action_loss(model, z_obs: torch.Tensor, z_fut: torch.Tensor | None,
                      actions: torch.Tensor, context: dict,
                      action_mask: torch.Tensor | None = None, *, lambda_a: float = 1.0,
                      lambda_s: float = 1.0, lambda_f: float = 0.0,
                      sched_z: FlowScheduler | None = None, sched_a: FlowScheduler | None = None,
                      generator: torch.Generator | None = None,
                      aux: Callable[[dict], tuple[torch.Tensor, dict]] | None = None,
                      shared_t: bool = False) -> tuple[torch.Tensor, dict]:
    """L = lambda_a L_action + lambda_s L_semantic + lambda_f L_future (eq. L_train)
    -> (loss, {"action", "semantic", "future", "loss"} as floats).

    ``z_fut`` None trains the action stream alone; ``action_mask (b, H)`` False = padding;
    ``shared_t``: ``t_z = t_a`` (the main text), else drawn from ``sched_z`` (the appendix);
    ``aux(out) -> (weighted loss, terms)`` is added to the total (``policy.objects``).
    """
    b = actions.shape[0]
    sched_z = sched_z or FlowScheduler(model.cfg.shift)
    sched_a = sched_a or FlowScheduler(model.cfg.shift)
    check(z_fut is not None or (lambda_s == 0 and lambda_f == 0), "z_fut",
          "future latents when lambda_s or lambda_f is non-zero", None)
    if action_mask is None:
        action_mask = torch.ones(actions.shape[:2], dtype=torch.bool, device=actions.device)
    check(tuple(action_mask.shape) == tuple(actions.shape[:2]) and action_mask.dtype == torch.bool,
          "action_mask", f"a bool tensor of shape {tuple(actions.shape[:2])}",
          (tuple(action_mask.shape), str(action_mask.dtype)))

    t_a = sched_a.sample(b, generator, actions.device)
    eps_a = randn_like(actions, generator)
    a_t = interpolate(actions, eps_a, t_a)
    z_fut_t = t_z = eps_z = None
    if z_fut is not None:
        t_z = t_a.clone() if shared_t else sched_z.sample(b, generator, actions.device)
        eps_z = randn_like(z_fut, generator)
        z_fut_t = interpolate(z_fut, eps_z, t_z)

    out = model(z_obs, z_fut_t, a_t, t_z, t_a, context)
    w = action_mask[..., None].to(actions.dtype)
    err_a = (out["v_a"] - velocity_target(actions, eps_a)) ** 2
    L_action = (err_a * w).sum() / (w.sum() * actions.shape[-1]).clamp_min(1.0)
    zero = actions.new_zeros(())
    L_semantic = (F.mse_loss(out["v_s"], velocity_target(z_fut, eps_z)) if z_fut is not None
                  else zero)
    L_future = (F.smooth_l1_loss(layer_norm(out["z_future_hat"]), layer_norm(z_fut))
                if z_fut is not None else zero)
    loss = lambda_a * L_action + lambda_s * L_semantic + lambda_f * L_future
    extra = {}
    if aux is not None:
        L_aux, extra = aux(out)
        loss = loss + L_aux
    terms = {name: float(v.detach()) for name, v in (("action", L_action), ("semantic", L_semantic),
                                                      ("future", L_future), ("loss", loss))}
    return loss, {**terms, **extra}
