"""The fruit task: observation/action contract, determinism, success and failure reasons."""

import numpy as np
import pytest

from leapbot_lite.config import ConfigError
from leapbot_lite.sim import props, ur5
from leapbot_lite.sim.task import WorldConfig, make_env

HOME = np.concatenate([ur5.HOME_QPOS, [0.0]]).astype(np.float32)


@pytest.fixture(scope="module")
def env():
    return make_env(WorldConfig.preset("toy"))


def test_observation_contract(env):
    obs = env.reset(3)
    S = env.cfg.image_size
    for view in ("third", "wrist"):
        assert obs[view].shape == (S, S, 3) and obs[view].dtype == np.uint8
        assert obs[view].std() > 5          # a real image, not a blank buffer
    assert obs["proprio"].shape == (7,) and obs["proprio"].dtype == np.float32
    assert obs["qpos"].shape == (env.model.nq,) and obs["qpos"].dtype == np.float32
    assert env.fruit in obs["instruction"] and env.container in obs["instruction"]
    np.testing.assert_allclose(obs["proprio"][:6], ur5.HOME_QPOS, atol=1e-3)
    assert env.tcp_position().shape == (3,)
    assert isinstance(env.model_signature(), str) and len(env.model_signature()) == 16


def test_step_contract_and_errors(env):
    env.reset(0)
    obs, reward, done, info = env.step(HOME)
    assert set(info) >= {"success", "failure_reason"} and not done and reward == 0.0
    with pytest.raises(ConfigError, match="action"):
        env.step(np.zeros(6, np.float32))
    with pytest.raises(ConfigError, match="seed"):
        env.reset(-1)


def test_instructions_and_scenes_vary_with_seed(env):
    seen = {env.reset(s, images=False)["instruction"] for s in range(12)}
    assert len(seen) >= 5


def test_same_seed_same_episode():
    a, b = make_env(WorldConfig.preset("toy")), make_env(WorldConfig.preset("toy"))
    oa, ob = a.reset(5), b.reset(5)
    rng = np.random.default_rng(0)
    for _ in range(3):
        act = HOME + np.r_[rng.normal(0, 0.05, 6), 0].astype(np.float32)
        oa, *_ = a.step(act)
        ob, *_ = b.step(act)
    for k in ("third", "wrist", "proprio", "qpos"):
        np.testing.assert_array_equal(oa[k], ob[k])
    assert a.model_signature() == b.model_signature()


def _put(env, name, x, y, z):
    a = env.free_qadr[name]
    env.data.qpos[a:a + 7] = (x, y, z, 1, 0, 0, 0)
    env.data.qvel[:] = 0


def test_success_when_fruit_released_inside_named_container(env):
    env.reset(0, images=False)
    c, _ = env.object_pose(env.container)
    spec = props.CONTAINERS[env.container]
    _put(env, env.fruit, c[0], c[1], spec.floor_z + props.FRUITS[env.fruit].rest_z + 0.005)
    done, info = False, {}
    for _ in range(5):
        _, r, done, info = env.step(HOME, images=False)
        if done:
            break
    assert info["success"] and r == 1.0 and info["failure_reason"] is None


def test_not_success_while_still_grasped_or_closed(env):
    env.reset(0, images=False)
    c, _ = env.object_pose(env.container)
    _put(env, env.fruit, c[0], c[1], 0.05)
    closed = HOME.copy()
    closed[6] = 1.0    # gripper commanded closed: not "released"
    _, _, done, info = env.step(closed, images=False)
    assert not info["success"] and not done


def test_wrong_container_and_dropped(env):
    env.reset(1, images=False)
    other = next(c for c in env.cfg.containers if c != env.container)
    c, _ = env.object_pose(other)
    _put(env, env.fruit, c[0], c[1], 0.06)
    reasons = [env.step(HOME, images=False)[3]["failure_reason"] for _ in range(3) if not env.done]
    assert "wrong_container" in reasons
    env.reset(1, images=False)
    _put(env, env.fruit, 0.0, 1.2, 0.05)      # beyond the table's edge
    _, _, done, info = env.step(HOME, images=False)
    assert done and info["failure_reason"] == "dropped"


def test_physics_divergence_ends_episode_as_failure(env):
    env.reset(2, images=False)
    env.data.qvel[:] = 1e12                  # blow the simulation up
    obs, r, done, info = env.step(HOME)
    assert done and not info["success"] and info["failure_reason"] == "physics_diverged"
    assert np.all(np.isfinite(obs["proprio"])) and obs["third"].shape[-1] == 3
    env.reset(2, images=False)               # the env stays usable
    assert not env.done


def test_nan_action_is_a_failure_not_a_crash(env):
    env.reset(2, images=False)
    bad = HOME.copy()
    bad[0] = np.nan
    _, _, done, info = env.step(bad, images=False)
    assert done and info["failure_reason"] == "invalid_action"


def test_timeout():
    env = make_env(WorldConfig(max_steps=3))
    env.reset(0, images=False)
    infos = [env.step(HOME, images=False)[3] for _ in range(3)]
    assert infos[-1]["failure_reason"] == "timeout" and env.done
    with pytest.raises(ConfigError, match="env.step"):
        env.step(HOME)


def test_model_signature_ignores_image_size_but_not_physics():
    base = make_env(WorldConfig(image_size=64)).model_signature()
    assert make_env(WorldConfig(image_size=96)).model_signature() == base
    assert make_env(WorldConfig(physics_timestep=0.002)).model_signature() != base


def test_gym_style_spaces_describe_reset_and_step(env):
    """``action_space`` / ``observation_space`` (gym-style Box specs) match what the env does."""
    act, spaces = env.action_space, env.observation_space
    assert act.shape == (7,) and act.dtype == np.float32
    np.testing.assert_allclose(act.low[:6], env.model.actuator_ctrlrange[:6, 0])
    np.testing.assert_allclose(act.high[:6], env.model.actuator_ctrlrange[:6, 1])
    assert (act.low[6], act.high[6]) == (0.0, 1.0)
    assert act.contains(HOME) and not act.contains(HOME[:6]) and not act.contains(act.high + 1)
    obs = env.reset(0)
    assert set(spaces) == set(obs) - {"instruction"} and isinstance(obs["instruction"], str)
    for _ in range(2):
        for k, space in spaces.items():
            assert space.contains(obs[k]), k
        obs, reward, done, info = env.step(HOME)
        assert isinstance(reward, float) and isinstance(done, bool) and isinstance(info, dict)
