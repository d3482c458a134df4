"""The pick-and-place task: "put the <fruit> in the <container>" with a UR5e, in dm_control.

Interface: gym-style (the classic four-tuple API): ``obs = env.reset(seed)`` and
``obs, reward, done, info = env.step(action)``, with ``env.action_space`` and
``env.observation_space`` as :class:`Box` specs. ``env.physics`` is a
``dm_control.mujoco.Physics`` built once from the MJCF of :mod:`leapbot_lite.sim.world`; a reset
edits state and model fields only (no recompile).
Action (7,) float32: 6 joint position targets (rad) + gripper in [0, 1] (1 = closed), held
for ``1 / control_hz`` s. Observation: ``third``/``wrist`` uint8 (S, S, 3), ``proprio`` (7,) =
6 joint angles + gripper opening in [0, 1] (1 = open), ``instruction``, ``qpos`` (nq,).
Success: the named fruit rests inside the named container and is released (gripper open, no
finger contact). Failures end the episode with a reason: ``timeout``, ``physics_diverged``,
``dropped`` (fruit off the table), ``wrong_container``, ``invalid_action``.
"""

from __future__ import annotations

import hashlib
import logging
from dataclasses import dataclass

from leapbot_lite.config import ConfigError, check, get_scale

import mujoco
import numpy as np
from dm_control import mujoco as dm_mujoco
from dm_control.rl.control import PhysicsError

from leapbot_lite.sim import props, ur5, world
from leapbot_lite.sim.layout import FRUIT_LAYOUTS, sample_layout
from leapbot_lite.sim.perturbations import (ModelPerturber, SensorNoise, axis_rng, instruction,
                                            robot_init, validate_perturb)
from leapbot_lite.sim.render import RENDER_MODES, CameraRenderer, MultiViewRenderer

log = logging.getLogger(__name__)


@dataclass
class WorldConfig:
    """The simulated world. ``preset(scale)``: toy/small run here, paper = 384 px frames."""

    image_size: int = 64
    control_hz: int = 10
    max_steps: int = 80
    physics_timestep: float = 0.004   # 25 substeps per 10 Hz control step
    noslip_iterations: int = 0
    fruits: tuple = ("banana", "orange", "apple", "starfruit")
    containers: tuple = ("blue bowl", "basket", "plate")
    render_mode: str = "fast"
    robot: str = "builtin"
    # "slots": four fixed slots shuffled, +-2 cm (LIBERO-style initial states); "uniform":
    # fruits anywhere in the region, any yaw (docs/experiments.md compares the two)
    fruit_layout: str = "slots"

    def __post_init__(self):
        self.fruits, self.containers = tuple(self.fruits), tuple(self.containers)
        check(isinstance(self.image_size, int) and 16 <= self.image_size <= 512, "image_size",
              "an int in [16, 512]", self.image_size)
        check(isinstance(self.control_hz, int) and 5 <= self.control_hz <= 50, "control_hz",
              "an int in [5, 50]", self.control_hz)
        check(isinstance(self.max_steps, int) and self.max_steps >= 1, "max_steps",
              "a positive int", self.max_steps)
        check(0 < self.physics_timestep <= 0.005, "physics_timestep", "in (0, 0.005] s",
              self.physics_timestep)
        n_sub = 1.0 / (self.control_hz * self.physics_timestep)
        check(abs(n_sub - round(n_sub)) < 1e-6, "physics_timestep",
              f"a divisor of 1/control_hz = {1 / self.control_hz} s", self.physics_timestep)
        check(0 <= self.noslip_iterations <= 50, "noslip_iterations", "in [0, 50]",
              self.noslip_iterations)
        check(len(self.fruits) >= 1 and set(self.fruits) <= set(props.FRUITS), "fruits",
              f"a non-empty subset of {tuple(props.FRUITS)}", self.fruits)
        check(len(self.containers) >= 1 and set(self.containers) <= set(props.CONTAINERS),
              "containers", f"a non-empty subset of {tuple(props.CONTAINERS)}", self.containers)
        check(self.render_mode in RENDER_MODES, "render_mode", f"one of {RENDER_MODES}",
              self.render_mode)
        check(self.robot in ("builtin", "menagerie"), "robot", "'builtin' or 'menagerie'",
              self.robot)
        check(self.fruit_layout in FRUIT_LAYOUTS, "fruit_layout", f"one of {FRUIT_LAYOUTS}",
              self.fruit_layout)

    @property
    def n_substeps(self) -> int:
        return int(round(1.0 / (self.control_hz * self.physics_timestep)))

    @classmethod
    def preset(cls, scale: str | None = None) -> "WorldConfig":
        scale = get_scale(scale)   # paper: 384x384 frames; JEPA here works on 64x64 frames
        return cls(image_size=384 if scale == "paper" else 64, control_hz=10,
                   max_steps={"toy": 80, "small": 100, "paper": 120}[scale])


@dataclass(frozen=True, eq=False)
class Box:
    """A gym-style ``Box`` spec: arrays of ``shape`` and ``dtype`` with ``low <= x <= high``."""

    low: np.ndarray
    high: np.ndarray
    dtype: np.dtype

    @property
    def shape(self) -> tuple:
        return self.low.shape

    def contains(self, x) -> bool:
        x = np.asarray(x)
        return bool(x.shape == self.shape and x.dtype == self.dtype
                    and np.all(x >= self.low) and np.all(x <= self.high))


def _box(low, high, shape, dtype) -> Box:
    return Box(np.broadcast_to(np.asarray(low, dtype), shape).copy(),
               np.broadcast_to(np.asarray(high, dtype), shape).copy(), np.dtype(dtype))


class UR5FruitEnv:
    """Gym-style environment around a dm_control Physics of the fruit world (see module doc):
    ``reset(seed) -> obs``, ``step(action) -> (obs, reward, done, info)``."""

    def __init__(self, cfg: WorldConfig, perturb: dict | None = None):
        self.cfg = cfg
        self.perturb = validate_perturb(perturb)
        if cfg.robot == "menagerie":
            ur5.menagerie_ur5e_xml()   # raises ConfigError offline, naming the built-in model
            raise ConfigError("robot: expected 'builtin' (the Menagerie meshes were found, but "
                              "this release simulates the built-in primitive UR5e), got "
                              "'menagerie'")
        self.xml = world.scene_xml(cfg.physics_timestep, cfg.noslip_iterations, cfg.fruits,
                                   cfg.containers)
        self.physics = dm_mujoco.Physics.from_xml_string(self.xml)
        m = self.model = self.physics.model.ptr
        self.data = self.physics.data.ptr
        self._sig = hashlib.sha256(self.xml.encode()).hexdigest()[:16]
        self.arm_qadr = np.array([m.jnt_qposadr[m.joint(j).id] for j in ur5.ARM_JOINTS])
        self.arm_dadr = np.array([m.jnt_dofadr[m.joint(j).id] for j in ur5.ARM_JOINTS])
        self.finger_qadr = np.array([m.jnt_qposadr[m.joint(j).id] for j in ur5.FINGER_JOINTS])
        self.tcp_site = m.site("tcp").id
        self.flange_site = m.site("flange").id
        self.pad_geoms = {m.geom("pad_left").id, m.geom("pad_right").id}
        self.body = {n: m.body(props.body_name(n)).id
                     for n in (*cfg.fruits, *cfg.containers, *props.DISTRACTORS)}
        self.free_qadr = {n: m.jnt_qposadr[m.body_jntadr[b]] for n, b in self.body.items()}
        self.body_geoms = {n: set(np.flatnonzero(m.geom_bodyid == b)) for n, b in self.body.items()}
        self.perturber = ModelPerturber(m, world.TABLE_MATERIALS, world.FLOOR_MATERIALS)
        self._renderer: MultiViewRenderer | None = None
        self._scratch = mujoco.MjData(m)
        self.seed = None
        self.fruit = self.container = self.instruction = None
        self.t = 0
        self.done = True

    # ---------------------------------------------------------------- specs
    @property
    def action_space(self) -> Box:
        """(7,) float32: joint targets within the actuators' ranges, gripper in [0, 1]. ``step``
        clips an action to this box; a non-finite one ends the episode (``invalid_action``)."""
        r = self.model.actuator_ctrlrange[:6]
        return _box(np.r_[r[:, 0], 0.0], np.r_[r[:, 1], 1.0], (7,), np.float32)

    @property
    def observation_space(self) -> dict[str, Box]:
        """The observation's arrays (``"instruction"``, a str, is not in it)."""
        S, inf = self.cfg.image_size, np.inf
        return {"third": _box(0, 255, (S, S, 3), np.uint8),
                "wrist": _box(0, 255, (S, S, 3), np.uint8),
                "proprio": _box(-inf, inf, (7,), np.float32),
                "qpos": _box(-inf, inf, (self.model.nq,), np.float32)}

    # ---------------------------------------------------------------- public helpers
    def set_perturbation(self, perturb: dict | None) -> None:
        """Change the perturbation (axis -> severity); takes effect at the next ``reset``."""
        self.perturb = validate_perturb(perturb)

    def model_signature(self) -> str:
        """Short SHA-256 of the MJCF string (stored in episodes, checked by the viewer)."""
        return self._sig

    def tcp_position(self) -> np.ndarray:
        """(3,) tool centre point in the world frame."""
        return self.data.site_xpos[self.tcp_site].copy()

    def fk_tcp(self, qpos6) -> np.ndarray:
        """(3,) TCP position for arm joints ``qpos6`` (6,), by MuJoCo kinematics."""
        q = np.asarray(qpos6, dtype=np.float64)
        check(q.shape == (6,), "qpos6", "shape (6,)", q.shape)
        d = self._scratch
        d.qpos[:] = self.data.qpos
        d.qpos[self.arm_qadr] = q
        mujoco.mj_kinematics(self.model, d)
        return d.site_xpos[self.tcp_site].copy()

    def gripper_opening(self) -> float:
        """Opening fraction in [0, 1] (1 = fully open)."""
        q = self.data.qpos[self.finger_qadr]
        return float(np.clip(q.sum() / (2 * ur5.FINGER_STROKE), 0.0, 1.0))

    def renderer(self) -> MultiViewRenderer:
        """The observation renderer (both views per call), created on first use."""
        if self._renderer is None:
            self._renderer = MultiViewRenderer(self.model, self.cfg.image_size,
                                               self.cfg.render_mode)
        return self._renderer

    def render(self, camera: str = "third", size: int = 240, mode: str = "pretty") -> np.ndarray:
        """A single (size, size, 3) uint8 frame of any camera (figures; not the observation)."""
        key = (camera, size, mode)
        cache = self.__dict__.setdefault("_figure_renderers", {})
        if key not in cache:
            cache[key] = CameraRenderer(self.model, size, size, mode, cameras=(camera,))
        return cache[key].render(self.data, camera)

    def close(self) -> None:
        """Free the GL contexts of the renderers (the env stays usable; they are re-created)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        for r in self.__dict__.pop("_figure_renderers", {}).values():
            r.close()

    def object_pose(self, name: str) -> tuple[np.ndarray, float]:
        """World position (3,) and yaw (rad) of a fruit/container/distractor body."""
        b = self.body[name]
        R = self.data.xmat[b].reshape(3, 3)
        return self.data.xpos[b].copy(), float(np.arctan2(R[1, 0], R[0, 0]))

    # ---------------------------------------------------------------- episode
    def reset(self, seed: int, images: bool = True) -> dict:
        """Start the episode of ``seed`` (required: it fixes the scene) -> the first ``obs``
        (without ``third``/``wrist`` when not ``images``)."""
        check(isinstance(seed, (int, np.integer)) and seed >= 0, "seed", "a non-negative int", seed)
        self.seed = int(seed)
        m, d = self.model, self.data
        rng = np.random.default_rng([self.seed, 0])
        self.fruit = self.cfg.fruits[int(rng.integers(len(self.cfg.fruits)))]
        self.container = self.cfg.containers[int(rng.integers(len(self.cfg.containers)))]
        self.instruction = instruction(self.fruit, self.container, props.FRUITS[self.fruit].colour,
                                       self.perturb.get("language", 0.0),
                                       axis_rng(self.seed, "language"))
        self.perturber.apply(self.perturb, self.seed, world.THIRD_CAMERA_TARGET)
        mujoco.mj_resetData(m, d)
        layout = sample_layout(self.cfg.fruits, self.cfg.containers, rng,
                               self.perturb.get("layout", 0.0), axis_rng(self.seed, "layout"),
                               self.cfg.fruit_layout)
        for name, (x, y, yaw) in layout["containers"].items():
            layout["free"][name] = (x, y, 0.0, yaw)
        for name in props.DISTRACTORS:   # parked distractors float, invisible, without contacts
            active = name in layout["free"]
            m.body_gravcomp[self.body[name]] = 0.0 if active else 1.0
            for g in self.body_geoms[name]:
                m.geom_rgba[g, 3] = 1.0 if active else 0.0
                m.geom_contype[g] = m.geom_conaffinity[g] = 1 if active else 0
        for name, (x, y, z, yaw) in layout["free"].items():
            a = self.free_qadr[name]
            d.qpos[a:a + 3] = (x, y, z)
            d.qpos[a + 3:a + 7] = (np.cos(yaw / 2), 0, 0, np.sin(yaw / 2))
        q0 = robot_init(ur5.HOME_QPOS, self.perturb.get("robot", 0.0), self.seed)
        q0 = np.clip(q0, ur5.JOINT_RANGES[:, 0], ur5.JOINT_RANGES[:, 1])
        d.qpos[self.arm_qadr] = q0
        d.qpos[self.finger_qadr] = ur5.FINGER_STROKE
        d.ctrl[:6] = q0
        d.ctrl[6] = ur5.gripper_ctrl(0.0)
        mujoco.mj_forward(m, d)
        mujoco.mj_step(m, d, 25)   # let contacts settle (0.05 s)
        self.noise = SensorNoise(self.perturb.get("noise", 0.0), self.seed)
        self._warnings = self._bad_warnings()
        self.t, self.done = 0, False
        self.last_gripper = 0.0
        return self.observation(images)

    def observation(self, images: bool = True) -> dict:
        d = self.data
        proprio = np.concatenate([d.qpos[self.arm_qadr], [self.gripper_opening()]])
        proprio = proprio.astype(np.float32)
        obs = {"proprio": self.noise.proprio(proprio), "instruction": self.instruction,
               "qpos": d.qpos.astype(np.float32)}
        if images:
            for view, img in self.renderer().render(d).items():   # third, then wrist
                obs[view] = self.noise.image(img)
        return obs

    def step(self, action, images: bool = True):
        """Apply ``action`` (7,) for one control period -> ``(obs, reward, done, info)``:
        reward 1.0 on success else 0.0; ``info``: ``success``, ``failure_reason``, ``step``."""
        check(not self.done, "env.step", "a call after reset() and before the episode ends",
              "a finished episode")
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        check(a.shape == (7,), "action", "shape (7,)", np.asarray(action).shape)
        self.t += 1
        failure = None
        if not np.all(np.isfinite(a)):
            failure = "invalid_action"
        else:
            m, d = self.model, self.data
            d.ctrl[:6] = np.clip(a[:6], m.actuator_ctrlrange[:6, 0], m.actuator_ctrlrange[:6, 1])
            self.last_gripper = float(np.clip(a[6], 0.0, 1.0))
            d.ctrl[6] = ur5.gripper_ctrl(self.last_gripper)
            try:
                with np.errstate(all="ignore"):
                    mujoco.mj_step(m, d, self.cfg.n_substeps)
            except (PhysicsError, mujoco.FatalError) as e:  # pragma: no cover - defensive
                log.warning("physics error: %s", e)
                failure = "physics_diverged"
            if failure is None and self._diverged():
                failure = "physics_diverged"
        success, reason = (False, failure) if failure else self._evaluate()
        if reason is None and self.t >= self.cfg.max_steps and not success:
            reason = "timeout"
        self.done = success or reason is not None
        if failure == "physics_diverged":
            mujoco.mj_resetData(self.model, self.data)   # keep rendering valid
            mujoco.mj_forward(self.model, self.data)
        info = {"success": bool(success), "failure_reason": reason, "step": self.t}
        return self.observation(images), float(success), self.done, info

    _BAD = (mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL,
            mujoco.mjtWarning.mjWARN_BADQACC)

    def _bad_warnings(self) -> int:
        """MuJoCo's instability counters (it resets the state itself when one fires)."""
        return int(sum(self.data.warning[w].number for w in self._BAD))

    def _diverged(self) -> bool:
        d = self.data
        n = self._bad_warnings()
        bad = n > self._warnings or not np.all(np.isfinite(d.qpos)) or \
            not np.all(np.isfinite(d.qvel)) or np.abs(d.qvel).max() > 1e3
        self._warnings = n
        return bool(bad)

    def fruit_in_contact_with_pads(self) -> bool:
        geoms, n = self.body_geoms[self.fruit], self.data.ncon
        return any(g1 in self.pad_geoms and g2 in geoms or g2 in self.pad_geoms and g1 in geoms
                   for g1, g2 in zip(self.data.contact.geom1[:n].tolist(),
                                     self.data.contact.geom2[:n].tolist()))

    def inside(self, fruit: str, container: str) -> bool:
        """Is ``fruit`` within the footprint of ``container`` and low (resting on its floor or
        no higher than its rim, +2 cm)?"""
        p, _ = self.object_pose(fruit)
        c, yaw = self.object_pose(container)
        spec = props.CONTAINERS[container]
        rel = p[:2] - c[:2]
        if spec.square:
            cy, sy = np.cos(-yaw), np.sin(-yaw)
            rel = np.array([cy * rel[0] - sy * rel[1], sy * rel[0] + cy * rel[1]])
            ok_xy = np.abs(rel).max() < spec.inner_radius
        else:
            ok_xy = np.linalg.norm(rel) < spec.inner_radius
        top = max(spec.rim_z, spec.floor_z + props.FRUITS[fruit].rest_z if fruit in props.FRUITS
                  else spec.rim_z) + 0.02
        return bool(ok_xy and c[2] - 0.01 < p[2] < c[2] + top)

    def _evaluate(self) -> tuple[bool, str | None]:
        d = self.data
        p, _ = self.object_pose(self.fruit)
        b = self.body[self.fruit]
        speed = float(np.linalg.norm(d.cvel[b][3:]))
        if p[2] < -0.1 or np.any(np.abs(p[:2] - world.TABLE_CENTRE) > world.TABLE_HALF + 0.05):
            return False, "dropped"
        released = (self.last_gripper < 0.5 and self.gripper_opening() > 0.5
                    and not self.fruit_in_contact_with_pads())
        if not (released and speed < 0.05):
            return False, None
        if self.inside(self.fruit, self.container):
            return True, None
        wrong = any(c != self.container and self.inside(self.fruit, c) for c in self.cfg.containers)
        return False, "wrong_container" if wrong else None


def make_env(cfg: WorldConfig | None = None, perturb: dict | None = None) -> UR5FruitEnv:
    """The fruit world for ``cfg`` (default: ``WorldConfig.preset()``) under ``perturb``."""
    return UR5FruitEnv(cfg or WorldConfig.preset(), perturb)
