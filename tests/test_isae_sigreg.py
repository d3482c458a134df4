"""SIGReg / Epps-Pulley: floor on N(0, I), large off it, determinism, gradients, input errors."""

import pytest
import torch

from leapbot_lite.config import ConfigError
from leapbot_lite.isae.sigreg import (
    SIGReg,
    SIGRegConfig,
    epps_pulley,
    gaussian_floor,
    quadrature,
    random_directions,
    step_generator,
)



def test_quadrature_17_knots_on_0_3_and_floor_value():
    t, w = quadrature()
    assert t.shape == (17,) and float(t[0]) == 0.0 and float(t[-1]) == pytest.approx(3.0)
    # floor = integral of (1 - e^{-t^2}) e^{-t^2/2} over [-3, 3] ~ sqrt(2 pi) - sqrt(2 pi / 3) ~ 1.053
    assert gaussian_floor() == pytest.approx(1.0527, abs=2e-3)
    assert float(w[0]) == pytest.approx(3 / 16)  # end weight dt, interior 2 dt (folded symmetry)


def test_near_floor_on_gaussian_samples_for_any_n():
    reg = SIGReg(SIGRegConfig(num_slices=128, max_rows=4096, seed=3))
    g = torch.Generator().manual_seed(0)
    for n in (128, 2048):
        vals = torch.tensor(
            [float(reg(torch.randn(n, 16, generator=g), step=s)) for s in range(12)]
        )
        assert 0.7 < float(vals.mean()) < 1.5, (n, vals.mean())
        assert float(vals.mean()) == pytest.approx(reg.floor(), abs=0.35)


@pytest.mark.parametrize(
    "transform", ["scale_half", "scale_two", "shift", "anisotropic", "two_clusters"]
)
def test_large_off_gaussian(transform):
    g = torch.Generator().manual_seed(1)
    z = torch.randn(1024, 16, generator=g)
    z = {
        "scale_half": z * 0.5,
        "scale_two": z * 2.0,
        "shift": z + 3.0,
        "anisotropic": z * torch.linspace(0.1, 3.0, 16),
        # two clusters at +-3 along the first axis. (Independent uniform coordinates would NOT be
        # caught in 16-d: projections on random directions mix many independent coordinates and
        # are nearly Gaussian by the central limit theorem - a limit of any sliced test.)
        "two_clusters": z + 3.0 * torch.sign(torch.randn(1024, 1, generator=g)) * torch.eye(16)[0],
    }[transform]
    stat = float(SIGReg(SIGRegConfig(num_slices=256))(z, step=0))
    assert stat > 8 * gaussian_floor(), stat
    if transform == "shift":
        assert stat > 500


def test_same_seed_same_directions_and_rows_different_step_different():
    a1 = random_directions(8, 32, step_generator(5, 10))
    a2 = random_directions(8, 32, step_generator(5, 10))
    a3 = random_directions(8, 32, step_generator(5, 11))
    a4 = random_directions(8, 32, step_generator(6, 10))
    assert torch.equal(a1, a2)
    assert not torch.allclose(a1, a3) and not torch.allclose(a1, a4)
    assert torch.allclose(a1.norm(dim=0), torch.ones(32))
    # independent of the global RNG (all data-parallel ranks draw the same directions)
    z = torch.randn(5000, 8)
    reg = SIGReg(SIGRegConfig(num_slices=32, max_rows=256, seed=5))
    torch.manual_seed(0)
    v1 = reg(z, step=10)
    torch.manual_seed(123)
    torch.randn(7)
    v2 = reg(z, step=10)
    assert torch.equal(v1, v2)
    assert not torch.equal(v1, reg(z, step=11))


def test_internal_counter_advances():
    reg = SIGReg(SIGRegConfig(num_slices=16))
    z = torch.randn(64, 4)
    first = reg(z)
    assert reg.step == 1
    reg.set_step(0)
    assert torch.equal(reg(z), first)


def test_gradients_finite_and_pull_towards_gaussian():
    z = (torch.randn(256, 8) * 3 + 1).requires_grad_()
    reg = SIGReg(SIGRegConfig(num_slices=32))
    opt = torch.optim.Adam([z], lr=0.1)
    start = float(reg(z.detach(), step=0))
    for s in range(25):
        loss = reg(z, step=s)
        opt.zero_grad()
        loss.backward()
        assert torch.isfinite(z.grad).all()
        opt.step()
    assert float(reg(z.detach(), step=999)) < start / 3


def test_zero_direction_norm_does_not_nan():
    # a degenerate generator cannot give an exact zero column in practice; check the clamp path
    a = torch.zeros(4, 3)
    a = a / a.norm(dim=0, keepdim=True).clamp_min(1e-12)
    assert torch.isfinite(a).all()
    h = torch.zeros(10, 3)
    assert torch.isfinite(epps_pulley(h)).all()


def test_input_errors():
    reg = SIGReg()
    nan = torch.randn(32, 4).index_put_((torch.tensor(3), torch.tensor(1)), torch.tensor(torch.nan))
    for z, named in ((torch.randn(10), "z.shape"), (nan, "NaN")):  # 1-D, and a NaN entry
        with pytest.raises(ConfigError, match=named):
            reg(z)
    with pytest.raises(ConfigError, match="h"):
        epps_pulley(torch.randn(5))
    with pytest.raises(ConfigError, match="num_slices"):
        SIGRegConfig(num_slices=0)
    with pytest.raises(ConfigError, match="sigreg.step"):
        step_generator(0, -1)


def test_without_n_scaling_floor_is_about_one_over_n():
    g = torch.Generator().manual_seed(2)
    h = torch.randn(1000, 200, generator=g)
    raw = float(epps_pulley(h, scale_by_n=False).mean())
    assert raw * 1000 == pytest.approx(gaussian_floor(), rel=0.25)
