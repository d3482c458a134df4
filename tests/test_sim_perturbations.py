"""Each perturbation axis changes what it should and nothing else (model fields, state, obs)."""

import numpy as np
import pytest

from leapbot_lite.config import ConfigError
from leapbot_lite.sim import PERTURBATION_AXES, props
from leapbot_lite.sim.perturbations import parse_perturb, validate_perturb
from leapbot_lite.sim.task import WorldConfig, make_env

MODEL_FIELDS = ("cam_pos", "cam_quat", "cam_fovy", "light_pos", "light_dir", "light_diffuse",
                "light_ambient", "light_specular", "geom_rgba", "geom_matid", "geom_contype",
                "body_gravcomp", "body_pos", "geom_size")
SEED = 7


@pytest.fixture(scope="module")
def env():
    return make_env(WorldConfig.preset("toy"))


def snapshot(env, perturb):
    env.set_perturbation(perturb)
    obs = env.reset(SEED)
    m = env.model
    snap = {f: getattr(m, f).copy() for f in MODEL_FIELDS}
    snap["headlight"] = np.r_[m.vis.headlight.ambient, m.vis.headlight.diffuse]
    nq_arm = env.arm_qadr
    snap["arm_qpos"] = env.data.qpos[nq_arm].copy()
    objects = np.setdiff1d(np.arange(m.nq), np.r_[nq_arm, env.finger_qadr])
    snap["object_qpos"] = env.data.qpos[objects].copy()
    snap["instruction"] = obs["instruction"]
    snap["task"] = (env.fruit, env.container)
    for k in ("third", "wrist", "proprio"):
        snap[k] = obs[k].copy()
    return snap


def differs(a, b, key):
    if isinstance(a[key], str) or isinstance(a[key], tuple):
        return a[key] != b[key]
    return not np.allclose(a[key], b[key], atol=1e-4)


# axis -> keys that must change (everything else must stay as in the nominal episode)
EXPECTED = {
    "camera": {"cam_pos", "cam_quat", "cam_fovy", "third"},
    "robot": {"arm_qpos", "third", "wrist", "proprio"},
    "language": {"instruction"},
    "lighting": {"light_pos", "light_dir", "light_diffuse", "light_specular", "headlight",
                 "third", "wrist"},
    "background": {"geom_rgba", "geom_matid", "third", "wrist"},
    "noise": {"third", "wrist", "proprio"},
    "layout": {"object_qpos", "geom_rgba", "geom_contype", "body_gravcomp", "third", "wrist"},
}
MAY_CHANGE = {"camera": set(), "robot": set(), "language": set(), "lighting": {"light_ambient"},
              "background": set(), "noise": set(), "layout": set()}


def test_axes_list():
    assert PERTURBATION_AXES == ("camera", "robot", "language", "lighting", "background",
                                 "noise", "layout")
    assert set(EXPECTED) == set(PERTURBATION_AXES)


@pytest.mark.parametrize("axis", PERTURBATION_AXES)
def test_axis_changes_only_its_target(env, axis):
    nominal = snapshot(env, None)
    perturbed = snapshot(env, {axis: 1.0})
    changed = {k for k in nominal if differs(nominal, perturbed, k)}
    assert EXPECTED[axis] <= changed, f"{axis}: did not change {EXPECTED[axis] - changed}"
    extra = changed - EXPECTED[axis] - MAY_CHANGE[axis]
    assert not extra, f"{axis}: also changed {extra}"
    assert nominal["task"] == perturbed["task"]   # same fruit and container to fetch


def test_severity_zero_is_nominal(env):
    nominal = snapshot(env, None)
    zero = snapshot(env, {a: 0.0 for a in PERTURBATION_AXES})
    assert not {k for k in nominal if differs(nominal, zero, k)}


def test_reset_restores_nominal_model_after_perturbed_episode(env):
    nominal = snapshot(env, None)
    snapshot(env, {a: 1.0 for a in PERTURBATION_AXES})
    again = snapshot(env, None)
    assert not {k for k in nominal if differs(nominal, again, k)}


def test_background_touches_only_table_and_floor(env):
    nominal = snapshot(env, None)
    pert = snapshot(env, {"background": 1.0})
    rows = np.flatnonzero(np.any(nominal["geom_rgba"] != pert["geom_rgba"], axis=1))
    names = {env.model.geom(int(g)).name for g in rows}
    assert names <= {"table", "floor"} and names


def test_layout_adds_distractors_on_the_table(env):
    env.set_perturbation({"layout": 1.0})
    env.reset(SEED, images=False)
    on_table = [d for d in props.DISTRACTORS if env.object_pose(d)[0][2] > -0.05]
    assert len(on_table) >= 2
    env.set_perturbation(None)
    env.reset(SEED, images=False)
    assert all(env.object_pose(d)[0][2] < -0.5 for d in props.DISTRACTORS)


def test_camera_offset_grows_with_severity(env):
    cam = env.model.camera("third").id
    dists = []
    for s in (0.2, 1.0):
        d = []
        for seed in range(8):
            env.set_perturbation({"camera": s})
            env.reset(seed, images=False)
            pos = env.model.cam_pos[cam].copy()
            env.set_perturbation(None)
            env.reset(seed, images=False)
            d.append(np.linalg.norm(pos - env.model.cam_pos[cam]))
        dists.append(np.mean(d))
    assert dists[1] > 2 * dists[0] > 0


def test_language_paraphrase_keeps_the_objects(env):
    for s in range(6):
        env.set_perturbation(None)
        canonical = env.reset(s, images=False)["instruction"]
        env.set_perturbation({"language": 1.0})
        text = env.reset(s, images=False)["instruction"]
        assert text != canonical and env.fruit in text and env.container in text
    env.set_perturbation(None)


def test_validation_names_axis_and_level():
    with pytest.raises(ConfigError, match="perturb"):
        validate_perturb({"weather": 0.5})
    with pytest.raises(ConfigError, match="lighting"):
        validate_perturb({"lighting": 1.5})
    assert parse_perturb(["lighting=0.5", "camera=1"]) == {"lighting": 0.5, "camera": 1.0}
    with pytest.raises(ConfigError, match="AXIS=LEVEL"):
        parse_perturb(["lighting"])
