"""Static semantic cache: equals the joint forward (parity), differs (paper), immutable."""

import pytest
import torch

from leapbot_lite.config import ConfigError
from leapbot_lite.mot import (
    MoTConfig,
    WorldActionMoT,
    action_velocity,
    build_semantic_cache,
    sample_actions,
    sample_joint,
)
from leapbot_lite.mot.model import jitter_parameters_
from leapbot_lite.mot.synthetic import synthetic_inputs



def _model(variant, scale="toy", **fields):
    cfg = MoTConfig.preset(scale)
    cfg.mask_variant = variant
    for k, v in fields.items():
        setattr(cfg, k, v)
    torch.manual_seed(0)
    return jitter_parameters_(WorldActionMoT(cfg).eval(), std=0.1, seed=2), cfg


def test_parity_cache_equals_joint_forward():
    model, cfg = _model("parity")
    x = synthetic_inputs(cfg, batch=3, seed=0)
    t_z, t_a = torch.tensor([0.2, 0.5, 0.95]), torch.tensor([0.7, 0.1, 0.4])
    with torch.no_grad():
        cache = build_semantic_cache(model, x["z_obs"], x["context"])
        v_cached = action_velocity(model, cache, x["actions"], t_a)
        v_joint = model(x["z_obs"], x["z_fut"], x["actions"], t_z, t_a, x["context"])["v_a"]
        v_nofut = model(x["z_obs"], None, x["actions"], None, t_a, x["context"])["v_a"]
    assert v_cached.abs().max() > 0.1  # a non-trivial network
    assert torch.allclose(v_cached, v_joint, atol=1e-5, rtol=0)
    assert torch.allclose(v_cached, v_nofut, atol=1e-5, rtol=0)


def test_paper_cache_differs_when_future_tokens_present():
    model, cfg = _model("paper")
    x = synthetic_inputs(cfg, batch=2, seed=1)
    t = torch.tensor([0.3, 0.6])
    with torch.no_grad():
        cache = build_semantic_cache(model, x["z_obs"], x["context"])
        v_cached = action_velocity(model, cache, x["actions"], t)
        v_joint = model(x["z_obs"], x["z_fut"], x["actions"], t, t, x["context"])["v_a"]
        v_nofut = model(x["z_obs"], None, x["actions"], None, t, x["context"])["v_a"]
    assert (v_cached - v_joint).abs().max() > 1e-3       # the action stream read future keys
    assert torch.allclose(v_cached, v_nofut, atol=1e-5, rtol=0)  # same keys -> same output


def test_parity_cached_sampling_equals_joint_denoising_and_cache_is_immutable():
    model, cfg = _model("parity")
    x = synthetic_inputs(cfg, batch=2, seed=5)
    noise = torch.randn(2, cfg.horizon, cfg.action_dim, generator=torch.Generator().manual_seed(9))
    cache = build_semantic_cache(model, x["z_obs"], x["context"])
    versions = [(k._version, v._version) for k, v in cache.kv]
    snapshot = [(k.clone(), v.clone()) for k, v in cache.kv]
    a_cached = sample_actions(model, x["z_obs"], x["context"], cache=cache, noise=noise)
    a_joint, z_future = sample_joint(model, x["z_obs"], x["context"], noise=noise,
                                     generator=torch.Generator().manual_seed(3))


    assert a_cached.shape == (2, cfg.horizon, cfg.action_dim)
    assert z_future.shape == x["z_obs"].shape
    assert torch.allclose(a_cached, a_joint, atol=1e-5, rtol=0)
    assert [(k._version, v._version) for k, v in cache.kv] == versions
    assert all(torch.equal(k, k0) and torch.equal(v, v0)
               for (k, v), (k0, v0) in zip(cache.kv, snapshot))
    # the cache is reusable: a second chunk from the same cache gives the same answer
    again = sample_actions(model, x["z_obs"], x["context"], cache=cache, noise=noise)
    assert torch.equal(again, a_cached)


def test_sample_actions_deterministic_with_generator():
    model, cfg = _model("paper")
    x = synthetic_inputs(cfg, batch=2, seed=6)
    a1 = sample_actions(model, x["z_obs"], x["context"], generator=torch.Generator().manual_seed(1))
    a2 = sample_actions(model, x["z_obs"], x["context"], generator=torch.Generator().manual_seed(1))
    a3 = sample_actions(model, x["z_obs"], x["context"], generator=torch.Generator().manual_seed(2))
    assert torch.equal(a1, a2) and not torch.allclose(a1, a3)


def test_sample_temperature_scales_the_start_noise():
    model, cfg = _model("paper")
    x = synthetic_inputs(cfg, batch=2, seed=6)
    g = lambda k: torch.Generator().manual_seed(k)  # noqa: E731
    default = sample_actions(model, x["z_obs"], x["context"], generator=g(1))
    assert torch.equal(sample_actions(model, x["z_obs"], x["context"], generator=g(1),
                                      temperature=1.0), default)
    cold = [sample_actions(model, x["z_obs"], x["context"], generator=g(k), temperature=0.0)
            for k in (1, 2)]
    assert torch.equal(cold[0], cold[1])  # T = 0: the flow from a = 0, whatever the seed
    zero = torch.zeros(2, cfg.horizon, cfg.action_dim)
    assert torch.equal(cold[0], sample_actions(model, x["z_obs"], x["context"], noise=zero))
    half = sample_actions(model, x["z_obs"], x["context"], generator=g(1), temperature=0.5)
    assert not torch.allclose(half, default) and not torch.allclose(half, cold[0])


def test_cache_bad_shapes():
    model, cfg = _model("parity")
    x = synthetic_inputs(cfg, batch=2, seed=0)
    with pytest.raises(ConfigError, match="z_obs"):
        build_semantic_cache(model, x["z_obs"][:, :1], x["context"])
    cache = build_semantic_cache(model, x["z_obs"], x["context"])
    with pytest.raises(ConfigError, match="a_t"):
        action_velocity(model, cache, x["actions"][:1], torch.zeros(1))


def _reference_velocity(model, cache, a_t, t_a):
    """The action step written plainly: ``torch.cat`` of cached and action K/V, boolean masks."""
    import torch.nn.functional as F

    c_a = model.t_embed_a(t_a)[:, None]
    H_a = model.proj_a(a_t)
    for blk, (k_s, v_s), ckv in zip(model.blocks, cache.kv, cache.ctx_kv):
        m_a = blk.a.modulation(c_a, None)
        q_a, k_a, v_a = blk.a.qkv(H_a, m_a[0], m_a[1], model.rope_a)
        O = F.scaled_dot_product_attention(q_a, torch.cat([k_s, k_a], 2),
                                           torch.cat([v_s, v_a], 2), attn_mask=cache.action_mask)
        H_a = blk.a.after_attention(H_a, O, m_a[2])
        H_a = blk.a.cross_masked(H_a, ckv, cache.ctx_mask[:, None, None, :])
        H_a = blk.a.feed_forward(H_a, *m_a[3:])
    return model.final_a(H_a, c_a)


@pytest.mark.parametrize("variant,scale", [("paper", "toy"), ("parity", "toy"),
                                           ("paper", "small")])
def test_cached_steps_equal_the_concatenating_reference_bitwise(variant, scale):
    from leapbot_lite.mot.flow import FlowScheduler, euler_sample

    model, cfg = _model(variant, scale)
    x = synthetic_inputs(cfg, batch=3, seed=4)
    x["context"]["text_mask"][1, 2:] = False  # a padded instruction: the context mask matters
    with torch.no_grad():
        cache = build_semantic_cache(model, x["z_obs"], x["context"])
        grid = FlowScheduler(cfg.shift).grid(cfg.euler_steps)
        ref = euler_sample(lambda a, t: _reference_velocity(model, cache, a, t), x["actions"], grid)
        got = sample_actions(model, x["z_obs"], x["context"], cache=cache, noise=x["actions"])
        t = torch.tensor([0.1, 0.5, 0.9])
        assert torch.equal(action_velocity(model, cache, x["actions"], t),
                           _reference_velocity(model, cache, x["actions"], t))
    assert torch.equal(got, ref)


def test_sdpa_mask_is_none_when_all_true_else_additive():
    from leapbot_lite.mot.cache import sdpa_mask

    assert sdpa_mask(torch.ones(4, 6, dtype=torch.bool), torch.float32) is None
    m = torch.ones(2, 1, 1, 5, dtype=torch.bool)
    m[1, ..., 3:] = False
    add = sdpa_mask(m, torch.float32)
    assert add.dtype == torch.float32 and add.shape == m.shape
    assert torch.equal(add == 0, m) and bool(torch.isneginf(add[~m]).all())
    q, k = torch.randn(2, 2, 3, 8), torch.randn(2, 2, 5, 8)
    F = torch.nn.functional
    assert torch.equal(F.scaled_dot_product_attention(q, k, k, attn_mask=m),
                       F.scaled_dot_product_attention(q, k, k, attn_mask=add))


def test_reused_action_modulations_follow_the_weights():
    from leapbot_lite.mot.cache import _MODULATIONS, action_modulations

    model, cfg = _model("paper")
    x = synthetic_inputs(cfg, batch=1, seed=4)
    noise = torch.randn(1, cfg.horizon, cfg.action_dim, generator=torch.Generator().manual_seed(1))
    first = sample_actions(model, x["z_obs"], x["context"], noise=noise)
    assert len(_MODULATIONS[model]) == cfg.euler_steps  # one entry per grid point
    assert torch.equal(sample_actions(model, x["z_obs"], x["context"], noise=noise), first)
    # the terms equal a fresh computation, and an in-place weight update is seen at once
    t = torch.full((1,), 0.3)
    c_a = model.t_embed_a(t)[:, None]
    mods, _ = action_modulations(model, t)
    assert all(torch.equal(m, f) for m, f in zip(mods[0], model.blocks[0].a.modulation(c_a, None)))
    with torch.no_grad():
        model.blocks[0].a.adaLN[1].bias.add_(0.5)
    changed = sample_actions(model, x["z_obs"], x["context"], noise=noise)
    assert not torch.allclose(changed, first)
    _MODULATIONS.pop(model)
    assert torch.equal(sample_actions(model, x["z_obs"], x["context"], noise=noise), changed)
    # with gradients on, nothing is shared
    with torch.enable_grad():
        mods, _ = action_modulations(model, torch.full((1,), 0.7))
        assert mods[0][0].requires_grad
    assert all(k[0] != torch.full((1,), 0.7).numpy().tobytes() for k in _MODULATIONS[model])
