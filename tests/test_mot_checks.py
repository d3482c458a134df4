"""The notebook's live checks (``mot.checks``) report what the invariants require."""

import dataclasses

import pytest
import torch

from leapbot_lite.mot import MoTConfig, WorldActionMoT
from leapbot_lite.mot.checks import action_perturbation, cache_equivalence, gradient_flow
from leapbot_lite.mot.model import jitter_parameters_
from leapbot_lite.mot.synthetic import synthetic_inputs



@pytest.mark.parametrize("variant", ["paper", "parity"])
def test_checks(variant):
    cfg = dataclasses.replace(MoTConfig.preset("toy"), mask_variant=variant)
    torch.manual_seed(0)
    model = jitter_parameters_(WorldActionMoT(cfg), std=0.1, seed=5)
    x = synthetic_inputs(cfg, batch=2, seed=1)
    p = action_perturbation(model, x)
    assert p["v_s_bitwise_equal"] and p["z_future_hat_bitwise_equal"] and p["v_a_max_change"] > 0
    g = gradient_flow(model, x)
    assert g["L_semantic -> action tokens"] == 0 and g["L_semantic -> Action-DiT weights"] == 0
    assert g["L_action -> semantic input Proj"] > 0 and g["L_action -> semantic heads"] == 0
    assert (g["L_action -> future tokens"] > 0) == (variant == "paper")
    c = cache_equivalence(model, x)
    assert c["max_diff_vs_joint_without_future"] < 1e-5 and c["max_abs_v_a"] > 0.1
    assert (c["max_diff_vs_joint_with_future"] < 1e-5) == (variant == "parity")
