"""Mask variants as data, and the asymmetric invariants of the model: forward and gradients."""

import pytest
import torch

from leapbot_lite.config import ConfigError
from leapbot_lite.mot import MoTConfig, WorldActionMoT, world_action_loss
from leapbot_lite.mot.masks import (
    ACTION,
    ANCHOR,
    FUTURE,
    MASK_VARIANTS,
    MaskVariant,
    additive_mask,
    allowed_keys,
    build_mask,
    draw_mask,
)
from leapbot_lite.mot.model import jitter_parameters_
from leapbot_lite.mot.synthetic import synthetic_inputs



@pytest.mark.parametrize("variant", sorted(MASK_VARIANTS))
def test_mask_table(variant):
    M, types = build_mask(variant, n_anchor=3, n_future=4, n_action=2)
    assert M.shape == (9, 9) and M.dtype == torch.bool
    assert types.tolist() == [ANCHOR] * 3 + [FUTURE] * 4 + [ACTION] * 2
    sem = types != ACTION
    assert not M[sem][:, types == ACTION].any()            # semantic never sees action
    assert not M[types == ANCHOR][:, types == FUTURE].any()  # anchor sees only anchor
    assert M[types == ANCHOR][:, types == ANCHOR].all()
    assert M[types == FUTURE][:, types != ACTION].all()    # future sees anchor + future
    assert M[types == ACTION][:, (types == ANCHOR) | (types == ACTION)].all()
    sees_future = M[types == ACTION][:, types == FUTURE]
    assert sees_future.all() if variant == "paper" else not sees_future.any()
    add = additive_mask(M)
    assert (add[M] == 0).all() and torch.isinf(add[~M]).all()
    keys = allowed_keys(M, types, query=8)
    assert keys["action"] == [7, 8] and keys["anchor"] == [0, 1, 2]
    assert keys["future"] == ([3, 4, 5, 6] if variant == "paper" else [])


def test_draw_mask_and_bad_variant():
    M, types = build_mask("paper", 2, 2, 3)
    ax = draw_mask(M, types, query=5)
    assert ax.get_xlabel() == "key"
    with pytest.raises(ConfigError, match="mask_variant"):
        build_mask("nope", 1, 1, 1)
    with pytest.raises(ConfigError, match="semantic queries never"):
        MaskVariant("bad", ((True, False, False), (True, True, True), (True, True, True)), "")
    with pytest.raises(ConfigError, match="n_future"):
        build_mask("paper", 1, -1, 1)


def _model(variant):
    cfg = MoTConfig.preset("toy")
    cfg.mask_variant = variant
    torch.manual_seed(0)
    return jitter_parameters_(WorldActionMoT(cfg), std=0.1, seed=1), cfg


@pytest.mark.parametrize("variant", sorted(MASK_VARIANTS))
def test_perturbing_actions_leaves_semantic_outputs_bitwise_unchanged(variant):
    model, cfg = _model(variant)
    x = synthetic_inputs(cfg, batch=2, seed=0)
    t = torch.tensor([0.3, 0.8])
    with torch.no_grad():
        out1 = model(x["z_obs"], x["z_fut"], x["actions"], t, t, x["context"])
        out2 = model(x["z_obs"], x["z_fut"], 10 * torch.randn_like(x["actions"]), t,
                     torch.tensor([0.9, 0.1]), x["context"])
    assert torch.equal(out1["v_s"], out2["v_s"])                # bitwise
    assert torch.equal(out1["z_future_hat"], out2["z_future_hat"])
    assert not torch.allclose(out1["v_a"], out2["v_a"])          # the action stream did change
    # ... while perturbing the future tokens changes the action output only under "paper"
    with torch.no_grad():
        out3 = model(x["z_obs"], torch.randn_like(x["z_fut"]), x["actions"], t, t, x["context"])
    changed = not torch.allclose(out1["v_a"], out3["v_a"], atol=1e-6)
    assert changed == (variant == "paper")
    # anchor outputs never depend on the future tokens
    assert torch.equal(out1["z_future_hat"], out3["z_future_hat"])


@pytest.mark.parametrize("variant", sorted(MASK_VARIANTS))
def test_gradients_respect_the_mask(variant):
    model, cfg = _model(variant)
    x = synthetic_inputs(cfg, batch=2, seed=3)
    z_fut_t = x["z_fut"].clone().requires_grad_(True)
    a_t = x["actions"].clone().requires_grad_(True)
    t = torch.tensor([0.4, 0.7])
    out = model(x["z_obs"], z_fut_t, a_t, t, t, x["context"])
    # semantic loss -> no gradient into action tokens or any Action-DiT weight
    L_sem = out["v_s"].square().mean() + out["z_future_hat"].square().mean()
    action_w = [p for n, p in model.named_parameters()
                if ".a." in n or n.startswith(("proj_a", "t_embed_a", "final_a"))]
    g_a, *g_w = torch.autograd.grad(L_sem, [a_t, *action_w], allow_unused=True)
    assert g_a is None or torch.count_nonzero(g_a) == 0
    assert all(g is None or torch.count_nonzero(g) == 0 for g in g_w)
    # action loss -> reaches anchor-path weights (allowed), reaches future tokens only in "paper"
    out = model(x["z_obs"], z_fut_t, a_t, t, t, x["context"])
    L_act = out["v_a"].square().mean()
    g_fut, g_proj = torch.autograd.grad(L_act, [z_fut_t, model.proj_s.weight])
    assert torch.count_nonzero(g_proj) > 0
    if variant == "paper":
        assert torch.count_nonzero(g_fut) > 0
    else:
        assert torch.count_nonzero(g_fut) == 0


def test_action_loss_gradient_never_reaches_future_only_weights():
    """Parity: L_action reaches no semantic velocity head, future head or e_type[future]."""
    model, cfg = _model("parity")
    x = synthetic_inputs(cfg, batch=2, seed=4)
    model.zero_grad()
    loss, _ = world_action_loss(model, x["z_obs"], x["z_fut"], x["actions"], x["context"],
                                lambda_a=1.0, lambda_s=0.0, lambda_f=0.0,
                                generator=torch.Generator().manual_seed(0))


    loss.backward()
    for name, p in model.named_parameters():
        if name.startswith(("final_s", "future_head")):
            assert p.grad is None or torch.count_nonzero(p.grad) == 0, name
    assert torch.count_nonzero(model.e_type.weight.grad[FUTURE]) == 0
    assert torch.count_nonzero(model.e_type.weight.grad[ANCHOR]) > 0
