"""Action / proprio normalisation: statistics from valid steps, exact inverse, saved and restored."""

import pytest
import torch

from leapbot_lite.config import ConfigError
from leapbot_lite.policy.normalize import STD_FLOOR, Normalizer, Normalizers


def test_fit_uses_valid_steps_only_and_inverts():
    g = torch.Generator().manual_seed(0)
    a = torch.randn(50, 4, 7, generator=g) * torch.linspace(0.1, 3, 7) + torch.arange(7.0)
    mask = torch.ones(50, 4, dtype=torch.bool)
    mask[:, -1] = False
    a[:, -1] = 1e6  # padding garbage must not enter the statistics
    n = Normalizer(7).fit(a, mask)
    valid = a[:, :3].reshape(-1, 7)
    assert torch.allclose(n.mean, valid.mean(0), atol=1e-4)
    assert torch.allclose(n.std, valid.std(0, unbiased=False), atol=1e-4)
    z = n.normalize(a[:, :3])
    assert torch.allclose(z.reshape(-1, 7).mean(0), torch.zeros(7), atol=1e-4)
    assert torch.allclose(z.reshape(-1, 7).std(0, unbiased=False), torch.ones(7), atol=1e-4)
    assert torch.allclose(n.unnormalize(z), a[:, :3], atol=1e-4)


def test_constant_dimension_is_floored_and_roundtrip_dict():
    p = torch.randn(20, 7)
    p[:, 6] = 0.5  # a gripper that never moves
    norms = Normalizers.fit(torch.randn(20, 3, 7), torch.ones(20, 3, dtype=torch.bool), p)
    assert norms.proprio.std[6] == STD_FLOOR
    assert torch.isfinite(norms.proprio.normalize(p)).all()
    back = Normalizers.from_dict(norms.to_dict())
    assert torch.equal(back.proprio.std, norms.proprio.std)
    assert torch.equal(back.action.mean, norms.action.mean)
    sd = norms.action.state_dict()  # buffers travel with the model's weights
    assert set(sd) == {"mean", "std"}


def test_bad_inputs_name_the_field():
    with pytest.raises(ConfigError, match="last axis 7"):
        Normalizer(7).fit(torch.zeros(5, 6))
    with pytest.raises(ConfigError, match="valid rows"):
        Normalizer(7).fit(torch.zeros(3, 7), torch.tensor([True, False, False]))
    with pytest.raises(ConfigError, match="finite"):
        Normalizer(2).fit(torch.tensor([[0.0, float("nan")], [1.0, 2.0]]))
    with pytest.raises(ConfigError, match="kind"):
        Normalizer.from_dict({"kind": "min_max", "mean": [0.0], "std": [1.0]})


def test_delta_actions_are_targets_minus_current_joints_and_invert():
    from leapbot_lite.policy.normalize import from_model_actions, to_model_actions

    g = torch.Generator().manual_seed(1)
    a, s = torch.randn(5, 4, 7, generator=g), torch.randn(5, 7, generator=g)
    d = to_model_actions(a, s, "delta")
    assert torch.allclose(d[..., :6], a[..., :6] - s[:, None, :6])
    assert torch.equal(d[..., 6], a[..., 6])   # the gripper command stays absolute
    assert torch.allclose(from_model_actions(d, s, "delta"), a, atol=1e-6)
    assert to_model_actions(a, s, "absolute") is a
    assert torch.equal(a, from_model_actions(a, s, "absolute"))
    with pytest.raises(ConfigError, match="actions"):
        to_model_actions(a, s, "relative")
