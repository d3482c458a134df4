"""The UR5e model: forward kinematics against the published DH table, config validation,
the offline ``robot="menagerie"`` error."""

import numpy as np
import pytest

from leapbot_lite.config import ConfigError
from leapbot_lite.sim import ur5
from leapbot_lite.sim.task import WorldConfig, make_env

# Menagerie rounds the UR5e link lengths (d1 0.163 vs 0.1625, d4 0.134 vs 0.1333, ...): the
# flange position agrees with the DH table to ~1.3 mm; orientations agree exactly.
POS_TOL = 2.5e-3


@pytest.fixture(scope="module")
def env():
    return make_env(WorldConfig.preset("toy"))


def test_flange_pose_matches_ur5e_dh(env):
    import mujoco

    m, d = env.model, env._scratch
    rng = np.random.default_rng(0)
    worst = 0.0
    for _ in range(50):
        q = rng.uniform(ur5.JOINT_RANGES[:, 0], ur5.JOINT_RANGES[:, 1])
        d.qpos[env.arm_qadr] = q
        mujoco.mj_kinematics(m, d)
        T = ur5.dh_fk(q)
        err = np.linalg.norm(d.site_xpos[env.flange_site] - T[:3, 3])
        worst = max(worst, err)
        np.testing.assert_allclose(d.site_xmat[env.flange_site].reshape(3, 3), T[:3, :3],
                                   atol=1e-6)
    assert worst < POS_TOL, worst


def test_fk_tcp_matches_dh_with_tool_offset(env):
    rng = np.random.default_rng(1)
    for _ in range(10):
        q = rng.uniform(-3, 3, 6)
        np.testing.assert_allclose(env.fk_tcp(q), ur5.dh_fk(q, ur5.TCP_OFFSET)[:3, 3],
                                   atol=POS_TOL)


def test_home_pose_points_tool_down(env):
    T = ur5.dh_fk(ur5.HOME_QPOS)
    np.testing.assert_allclose(T[:3, 2], [0, 0, -1], atol=1e-4)
    np.testing.assert_allclose(env.fk_tcp(ur5.HOME_QPOS), [-0.134, 0.492, 0.488 - 0.134],
                               atol=2e-3)


def test_model_numbers_follow_menagerie(env):
    m = env.model
    kp = [m.actuator_gainprm[i, 0] for i in range(6)]
    assert kp == [2000, 2000, 2000, 500, 500, 500]
    assert [m.actuator_biasprm[i, 2] for i in range(6)] == [-400] * 3 + [-100] * 3
    elbow = m.joint("elbow_joint").id
    np.testing.assert_allclose(m.jnt_range[elbow], [-3.1415, 3.1415])
    stroke = m.jnt_range[m.joint("finger_left").id][1] + m.jnt_range[m.joint("finger_right").id][1]
    assert abs(stroke - 0.085) < 1e-9
    assert m.opt.cone == 1 and m.opt.impratio == 10   # elliptic cone


def test_gripper_fingers_are_coupled_and_close(env):
    obs = env.reset(0, images=False)
    assert obs["proprio"][6] > 0.95                    # starts open
    a = np.concatenate([ur5.HOME_QPOS, [1.0]]).astype(np.float32)
    for _ in range(5):
        obs, *_ = env.step(a, images=False)
    ql, qr = env.data.qpos[env.finger_qadr]
    assert abs(ql - qr) < 2e-3 and obs["proprio"][6] < 0.05


def test_dh_fk_rejects_bad_shape():
    with pytest.raises(ConfigError, match="q: expected shape"):
        ur5.dh_fk(np.zeros(5))


def test_menagerie_offline_fails_fast_naming_builtin():
    with pytest.raises(ConfigError, match="builtin"):
        make_env(WorldConfig(robot="menagerie"))


@pytest.mark.parametrize("field,value", [("image_size", 8), ("control_hz", 0), ("max_steps", 0),
                                         ("fruits", ("kiwi",)), ("containers", ()),
                                         ("render_mode", "ugly"), ("physics_timestep", 0.003),
                                         ("robot", "panda")])
def test_world_config_validation_names_field(field, value):
    with pytest.raises(ConfigError, match=field):
        WorldConfig(**{field: value})


def test_presets():
    toy, small, paper = (WorldConfig.preset(s) for s in ("toy", "small", "paper"))
    assert toy.image_size == 64 and toy.control_hz == 10 and paper.image_size == 384
    assert toy.n_substeps == 25 and small.max_steps >= toy.max_steps
