"""Tool-frame kinematics: the expert's joint targets -> tool targets -> joint targets again, and an
agent whose policy emits tool targets moving the real arm to them."""

import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from leapbot_lite.sim import Expert, rollout
from leapbot_lite.sim.kinematics import TOOL_DIM, ToolController, tool_targets
from leapbot_lite.sim.task import WorldConfig, make_env


@pytest.fixture(scope="module")
def env():
    return make_env(WorldConfig.preset("toy"), perturb={"robot": 0.5})


@pytest.fixture(scope="module")
def episode(env):
    return rollout(env, Expert(env), seed=2, record=False)


def test_tool_targets_are_the_pose_each_joint_target_reaches(env, episode):
    a = episode["actions"]
    tool = tool_targets(env, a)
    assert tool.shape == (len(a), TOOL_DIM) and tool.dtype == np.float32
    for t in (0, len(a) // 2, len(a) - 1):
        np.testing.assert_allclose(tool[t, :3], env.fk_tcp(a[t, :6]), atol=1e-6)
    np.testing.assert_allclose(np.hypot(tool[:, 3], tool[:, 4]), 1.0, atol=1e-5)
    np.testing.assert_array_equal(tool[:, 5], a[:, 6])
    # the expert keeps the tool pointing down, so its yaw is all the orientation there is
    assert np.abs(tool[:, 2]).max() < 0.6 and not np.allclose(tool[:, 3], tool[0, 3])


def test_tool_controller_recovers_the_expert_joint_targets(env, episode):
    a, proprio = episode["actions"], episode["proprio"]
    tool = tool_targets(env, a)
    ctl = ToolController(env)
    H = 16
    for s in range(0, len(a) - H, 10):
        q = ctl.joint_targets(proprio[s, :6], tool[s:s + H])
        assert q.shape == (H, 7) and q.dtype == np.float32
        np.testing.assert_allclose(q[:, :6], a[s:s + H, :6], atol=2e-3)
        np.testing.assert_array_equal(q[:, 6], np.clip(tool[s:s + H, 5], 0, 1))


def test_an_agent_with_tool_targets_moves_the_arm_there(env):
    """A fake tool-target policy (a point 8 cm below and 5 cm beside the start TCP, yaw 0.4):
    the agent turns it into joint targets and the arm's TCP ends there."""
    from leapbot_lite.evaluation.agent import WorldActionAgent

    env.reset(5, images=False)
    goal = env.tcp_position() + np.array([0.05, 0.0, -0.08])
    H = 8

    class Model:
        mot_cfg = SimpleNamespace(horizon=H)
        cfg = SimpleNamespace(raw_visual=0, actions="tool")
        record = {"latents": {"obs_clip": "repeat"}}

        def execute(self, r):
            return H

        def temperature(self, t):
            return 0.0

        def predict_chunk(self, z_obs, proprio, instruction, **kw):
            row = [*goal, math.cos(0.4), math.sin(0.4), 0.0]
            return torch.tensor([row] * H, dtype=torch.float32)

    from test_policy_encode import ClipFX, IdentityISAE

    agent = WorldActionAgent.from_model(Model(), ClipFX(), IdentityISAE())
    obs = env.reset(5)
    agent.reset(env, obs)
    infos = []
    for _ in range(H):
        obs, _, done, _ = env.step(agent.act(obs))
        infos.append(agent.step_info())
    assert np.linalg.norm(env.tcp_position() - goal) < 0.01
    # the viewer's predicted tool path is the FK of the joint targets: the goal itself
    assert infos[0]["new_chunk"] and not infos[1]["new_chunk"]
    np.testing.assert_allclose(infos[0]["predicted_tcp"][-1], goal, atol=2e-3)
