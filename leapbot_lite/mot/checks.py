"""Live checks of the asymmetric MoT's invariants (notebook 03): the semantic outputs are
bitwise unchanged by the action tokens, which losses reach which weights, and cached against
joint action velocities.
"""

from __future__ import annotations

import torch

from leapbot_lite.mot.cache import action_velocity, build_semantic_cache


def _times(b: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return torch.rand(b, generator=g), torch.rand(b, generator=g)


@torch.no_grad()
def action_perturbation(model, x: dict, seed: int = 0) -> dict:
    """Run the joint forward twice, the second time with other action tokens and t_a."""
    b = x["actions"].shape[0]
    t_z, t_a = _times(b, seed)
    g = torch.Generator().manual_seed(seed + 1)
    a2 = 10 * torch.randn(x["actions"].shape, generator=g)
    out1 = model(x["z_obs"], x["z_fut"], x["actions"], t_z, t_a, x["context"])
    out2 = model(x["z_obs"], x["z_fut"], a2, t_z, torch.rand(b, generator=g), x["context"])
    return {
        "v_s_bitwise_equal": bool(torch.equal(out1["v_s"], out2["v_s"])),
        "z_future_hat_bitwise_equal": bool(torch.equal(out1["z_future_hat"],
                                                       out2["z_future_hat"])),
        "v_a_max_change": float((out1["v_a"] - out2["v_a"]).abs().max()),
    }


def _nonzero(g: torch.Tensor | None) -> int:
    return 0 if g is None else int(torch.count_nonzero(g))


def gradient_flow(model, x: dict, seed: int = 0) -> dict:
    """Non-zero gradient entries reaching each input / weight group from each loss.

    ``L_semantic`` = mean(v_s^2) + mean(z_future_hat^2), ``L_action`` = mean(v_a^2) (any
    function of the outputs shows the dependency structure).
    """
    b = x["actions"].shape[0]
    t_z, t_a = _times(b, seed)
    z_fut = x["z_fut"].clone().requires_grad_(True)
    a_t = x["actions"].clone().requires_grad_(True)
    action_w = [p for n, p in model.named_parameters()
                if ".a." in n or n.startswith(("proj_a", "t_embed_a", "final_a"))]
    semantic_heads = [p for n, p in model.named_parameters()
                      if n.startswith(("final_s", "future_head"))]
    out = model(x["z_obs"], z_fut, a_t, t_z, t_a, x["context"])
    L_sem = out["v_s"].square().mean() + out["z_future_hat"].square().mean()
    L_act = out["v_a"].square().mean()
    g_sem = torch.autograd.grad(L_sem, [a_t, *action_w], retain_graph=True, allow_unused=True)
    g_act = torch.autograd.grad(L_act, [z_fut, model.proj_s.weight, *semantic_heads],
                                allow_unused=True)
    return {
        "L_semantic -> action tokens": _nonzero(g_sem[0]),
        "L_semantic -> Action-DiT weights": sum(_nonzero(g) for g in g_sem[1:]),
        "L_action -> future tokens": _nonzero(g_act[0]),
        "L_action -> semantic input Proj": _nonzero(g_act[1]),
        "L_action -> semantic heads": sum(_nonzero(g) for g in g_act[2:]),
    }


@torch.no_grad()
def cache_equivalence(model, x: dict, seed: int = 0) -> dict:
    """max |u^a| differences between cached inference and the joint forward."""
    b = x["actions"].shape[0]
    t_z, t_a = _times(b, seed)
    cache = build_semantic_cache(model, x["z_obs"], x["context"])
    v_cached = action_velocity(model, cache, x["actions"], t_a)
    v_joint = model(x["z_obs"], x["z_fut"], x["actions"], t_z, t_a, x["context"])["v_a"]
    v_nofut = model(x["z_obs"], None, x["actions"], None, t_a, x["context"])["v_a"]
    return {"mask_variant": model.cfg.mask_variant,
            "max_diff_vs_joint_with_future": float((v_cached - v_joint).abs().max()),
            "max_diff_vs_joint_without_future": float((v_cached - v_nofut).abs().max()),
            "max_abs_v_a": float(v_cached.abs().max())}
