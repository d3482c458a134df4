"""Flow matching: shift (applied once), schedulers, interpolant, loss, Euler on a 2-D mixture."""

import math

import pytest
import torch

from leapbot_lite.config import ConfigError
from leapbot_lite.mot import MoTConfig, WorldActionMoT
from leapbot_lite.mot.flow import (
    FlowScheduler,
    euler_sample,
    interpolate,
    shift_time,
    velocity_target,
    world_action_loss,
)
from leapbot_lite.mot.model import jitter_parameters_
from leapbot_lite.mot.synthetic import synthetic_inputs



def test_shift_formula():
    u = torch.tensor([0.0, 0.1, 0.5, 1.0])
    t = shift_time(u, 5.0)
    assert torch.allclose(t, torch.tensor([0.0, 0.5 / 1.4, 2.5 / 3.0, 1.0]))
    assert torch.allclose(shift_time(u, 1.0), u)  # s = 1 is the identity
    # P(t < x) = x / (s - (s - 1) x): 1/6 of shifted training times fall below 0.5 at s = 5
    t = FlowScheduler(5.0).sample(200_000, torch.Generator().manual_seed(0))
    assert (t < 0.5).float().mean().item() == pytest.approx(1 / 6, abs=0.005)
    assert 0 <= t.min() and t.max() <= 1


def test_grid_is_shifted_exactly_once():
    grid = FlowScheduler(5.0).grid(10)
    assert grid.shape == (11,) and grid[0] == 1 and grid[-1] == 0
    assert torch.all(grid[1:] < grid[:-1])
    assert grid[5].item() == pytest.approx(5 * 0.5 / (1 + 4 * 0.5))   # 0.833 at u = 0.5
    assert grid[9].item() == pytest.approx(5 * 0.1 / (1 + 4 * 0.1))   # 0.357 at u = 0.1
    twice = shift_time(shift_time(torch.tensor(0.5), 5.0), 5.0).item()
    assert abs(grid[5].item() - twice) > 0.1  # a double shift would be visibly different
    with pytest.raises(ConfigError, match="steps"):
        FlowScheduler().grid(0)
    with pytest.raises(ConfigError, match="shift"):
        FlowScheduler(0.0)


def test_interpolant_and_target():
    x, eps = torch.randn(4, 3), torch.randn(4, 3)
    t = torch.tensor([0.0, 1.0, 0.5, 0.25])
    xt = interpolate(x, eps, t)
    assert torch.allclose(xt[0], x[0]) and torch.allclose(xt[1], eps[1])
    assert torch.allclose(xt[2], 0.5 * (x[2] + eps[2]))
    # along the straight path dx_t/dt = eps - x
    h = 1e-3
    d = (interpolate(x, eps, t + h) - interpolate(x, eps, t)) / h
    assert torch.allclose(d, velocity_target(x, eps), atol=1e-3)


# --- Euler sampler on a known 2-D Gaussian mixture -------------------------------------------

MEANS = torch.tensor([[-2.0, 0.0], [2.0, 1.0], [0.0, -2.5]])
WEIGHTS = torch.tensor([0.5, 0.3, 0.2])
SIGMA = 0.3


def mixture_velocity(x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Exact u(x, t) = E[eps - x0 | x_t = x] for x_t = (1 - t) x0 + t eps, x0 ~ the mixture."""
    t = t[:, None, None]
    s2 = (1 - t) ** 2 * SIGMA ** 2 + t ** 2                       # (b, 1, 1)
    diff = x[:, None, :] - (1 - t) * MEANS[None]                 # (b, K, 2)
    logw = torch.log(WEIGHTS)[None] - (diff ** 2).sum(-1) / (2 * s2[..., 0]) - torch.log(s2[..., 0])
    w = torch.softmax(logw, dim=1)[..., None]                    # posterior over components
    e_x0 = MEANS[None] + (1 - t) * SIGMA ** 2 / s2 * diff
    e_eps = t / s2 * diff
    return (w * (e_eps - e_x0)).sum(1)


def test_euler_recovers_the_mixture():
    g = torch.Generator().manual_seed(0)
    x1 = torch.randn(6000, 2, generator=g)
    x0 = euler_sample(mixture_velocity, x1, FlowScheduler(5.0).grid(40))
    comp = torch.cdist(x0, MEANS).argmin(1)
    frac = torch.bincount(comp, minlength=3).float() / len(x0)
    assert torch.allclose(frac, WEIGHTS, atol=0.03), frac
    for k in range(3):
        pts = x0[comp == k]
        assert torch.allclose(pts.mean(0), MEANS[k], atol=0.1)
        assert pts.std(0).mean().item() == pytest.approx(SIGMA, abs=0.1)
    # and with the default 10 steps the modes are still found (coarser within-mode spread)
    x0_10 = euler_sample(mixture_velocity, x1, FlowScheduler(5.0).grid(10))
    frac10 = torch.bincount(torch.cdist(x0_10, MEANS).argmin(1), minlength=3).float() / len(x0)
    assert torch.allclose(frac10, WEIGHTS, atol=0.05)
    assert torch.cdist(x0_10, MEANS).min(1).values.median() < 0.5


def test_euler_sample_zero_velocity_is_identity():
    x = torch.randn(5, 3)
    still = euler_sample(lambda a, t: torch.zeros_like(a), x, FlowScheduler().grid(7))
    assert torch.equal(still, x)


# --- the world-action loss -------------------------------------------------------------------

def _model():
    cfg = MoTConfig.preset("toy")
    torch.manual_seed(0)
    return jitter_parameters_(WorldActionMoT(cfg), std=0.1, seed=3), cfg


def test_loss_terms_weights_and_pad_mask():
    model, cfg = _model()
    x = synthetic_inputs(cfg, batch=3, seed=0)
    args = (model, x["z_obs"], x["z_fut"], x["actions"], x["context"])
    gen = lambda: torch.Generator().manual_seed(7)
    weights = {"lambda_a": 1.0, "lambda_s": 0.5, "lambda_f": 2.0}
    loss, terms = world_action_loss(*args, **weights, generator=gen())
    assert set(terms) == {"action", "semantic", "future", "loss"}
    assert loss.item() == pytest.approx(terms["action"] + 0.5 * terms["semantic"]
                                        + 2.0 * terms["future"], rel=1e-5)
    assert all(math.isfinite(v) and v > 0 for v in terms.values())
    # same generator -> same loss (deterministic)
    loss2, _ = world_action_loss(*args, lambda_a=1.0, lambda_s=0.5, lambda_f=2.0, generator=gen())
    assert loss2.item() == loss.item()
    # padded steps do not count: with a model whose output ignores its inputs, changing the
    # padded targets leaves L_action unchanged (the real model mixes all action tokens)
    class ZeroModel:
        cfg = model.cfg

        def __call__(self, z_obs, z_fut_t, a_t, t_z, t_a, context):
            return {"v_a": torch.zeros_like(a_t), "v_s": torch.zeros_like(z_fut_t),
                    "z_future_hat": torch.zeros_like(z_fut_t)}

    mask = torch.ones(3, cfg.horizon, dtype=torch.bool)
    mask[:, cfg.horizon // 2:] = False
    a2 = x["actions"].clone()
    a2[:, cfg.horizon // 2:] += 100.0
    fake = (ZeroModel(), x["z_obs"], x["z_fut"])
    _, t1 = world_action_loss(*fake, x["actions"], x["context"], action_mask=mask, generator=gen())
    _, t2 = world_action_loss(*fake, a2, x["context"], action_mask=mask, generator=gen())
    assert t1["action"] == t2["action"]
    _, t3 = world_action_loss(*fake, a2, x["context"], generator=gen())
    assert t3["action"] > 100 * t1["action"]


def test_loss_without_future_and_bad_inputs():
    model, cfg = _model()
    x = synthetic_inputs(cfg, batch=2, seed=1)
    loss, terms = world_action_loss(model, x["z_obs"], None, x["actions"], x["context"],
                                    lambda_s=0.0, lambda_f=0.0)
    assert terms["semantic"] == 0 and terms["future"] == 0 and loss.item() == terms["action"]
    with pytest.raises(ConfigError, match="z_fut"):
        world_action_loss(model, x["z_obs"], None, x["actions"], x["context"], lambda_s=1.0)
    with pytest.raises(ConfigError, match="action_mask"):
        world_action_loss(model, x["z_obs"], x["z_fut"], x["actions"], x["context"],
                          action_mask=torch.ones(2, 3, dtype=torch.bool))


def test_one_batch_overfits():
    """Learning check: a few Adam steps on one batch lower the loss (toy, seconds)."""
    model, cfg = _model()
    x = synthetic_inputs(cfg, batch=2, seed=2)
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    losses = []
    for step in range(24):
        loss, _ = world_action_loss(model, x["z_obs"], x["z_fut"], x["actions"], x["context"],
                                    generator=torch.Generator().manual_seed(step % 4))
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert sum(losses[-4:]) < 0.7 * sum(losses[:4])
