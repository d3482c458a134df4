"""DART demonstrations: burst noise on the executed joint targets, the expert's own actions stored."""

import numpy as np
import pytest

from leapbot_lite.config import ConfigError
from leapbot_lite.sim import Expert, rollout
from leapbot_lite.sim.dart import ActionNoise
from leapbot_lite.sim.task import WorldConfig, make_env


@pytest.fixture(scope="module")
def env():
    return make_env(WorldConfig.preset("toy"))


@pytest.mark.parametrize("field,value", [("sigma", -0.1), ("p_start", 0.0), ("min_len", 0),
                                         ("max_len", 2)])
def test_bad_noise_settings_are_refused_by_name(field, value):
    with pytest.raises(ConfigError, match=field):
        ActionNoise(**{"sigma": 0.05, field: value})


def test_bursts_move_only_the_arm_and_depend_only_on_the_seed():
    cfg = ActionNoise(sigma=0.05, p_start=0.1)
    a = np.array([0.1, -1.0, 1.2, -1.5, -1.6, 0.3, 1.0], np.float32)
    runs = []
    for _ in range(2):
        push = cfg.episode(seed=11)
        runs.append(np.stack([push(a) for _ in range(400)]))
    np.testing.assert_array_equal(runs[0], runs[1])
    out = runs[0]
    assert np.all(out[:, 6] == a[6])  # the gripper is never perturbed
    moved = np.abs(out[:, :6] - a[:6]).max(1) > 0
    # bursts of 3..8 steps starting with probability 0.1 at quiet steps: ~30-40 % of steps
    assert 0.15 < moved.mean() < 0.6, moved.mean()
    other = np.stack([cfg.episode(seed=12)(a) for _ in range(400)])
    assert not np.array_equal(other, out)


def test_noisy_rollout_stores_the_experts_actions_and_executes_the_pushed_ones(env, monkeypatch):
    noise = ActionNoise(sigma=0.08, p_start=0.2)
    expert, returned, executed = Expert(env), [], []

    class Recording:
        needs_images = False

        def reset(self, env, obs):
            expert.reset(env, obs)

        def act(self, obs):
            returned.append(expert.act(obs).copy())
            return returned[-1]

    step = env.step
    monkeypatch.setattr(env, "step", lambda a, **kw: (executed.append(np.array(a)), step(a, **kw))[1])
    noisy = rollout(env, Recording(), seed=2, max_steps=30, record=False, noise=noise)
    monkeypatch.undo()
    np.testing.assert_array_equal(noisy["actions"], np.stack(returned))   # labels: the expert's
    pushed = np.abs(np.stack(executed) - noisy["actions"])
    assert np.all(pushed[:, 6] == 0)
    assert int((pushed[:, :6].max(1) > 0).sum()) == noisy["meta"]["noisy_steps"] > 0
    clean = rollout(env, Expert(env), seed=2, max_steps=30, record=False)
    assert np.linalg.norm(noisy["tcp"] - clean["tcp"], axis=1).max() > 0.01  # off the clean path


def test_disabled_noise_is_the_clean_rollout(env):
    a = rollout(env, Expert(env), seed=4, max_steps=12, record=False)
    b = rollout(env, Expert(env), seed=4, max_steps=12, record=False, noise=ActionNoise())
    np.testing.assert_array_equal(a["actions"], b["actions"])
    assert "noisy_steps" not in b["meta"]

