"""Scripted expert: an IK state machine acting through the 7-D action interface, and ``rollout``.

Phases: approach (above the fruit) -> descend -> grasp -> lift -> carry (above the container)
-> place (lower) -> release -> retreat. Each control step moves a commanded tool pose towards
the phase's waypoint (speed-capped), turns it into joint targets by damped least-squares IK on
the TCP site (``dq = Jᵀ (J Jᵀ + λ² I)⁻¹ e``, position + orientation error, tool pointing down),
and sends ``[q_target (6), gripper]``. The expert reads the simulator state (privileged), but
acts only through ``env.step(action)`` like a learned policy. A failed grasp (fruit not lifted)
is retried.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from leapbot_lite.sim import props, ur5

SAFE_Z, CARRY_Z = 0.13, 0.16      # TCP heights above the table (m)
MIN_TCP_Z = ur5.FINGER_TIP - ur5.TCP_OFFSET + 0.006   # fingertips 6 mm above the table


def tool_down_matrix(yaw: float) -> np.ndarray:
    """(3, 3) tool orientation: z down, fingers (x) along ``yaw``."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


class Expert:
    """IK state machine for :class:`~leapbot_lite.sim.task.UR5FruitEnv` (see module doc)."""

    needs_images = False

    def __init__(self, env, speed: float = 0.45, yaw_speed: float = 1.2, damping: float = 0.02,
                 max_retries: int = 2):
        self.env, self.speed, self.yaw_speed, self.damping = env, speed, yaw_speed, damping
        self.max_retries = max_retries
        self._scratch = mujoco.MjData(env.model)
        self._jac = np.zeros((6, env.model.nv))
        self.phase = None
        self._last_t = -1

    # ------------------------------------------------------------------ IK
    def ik(self, q0: np.ndarray, pos: np.ndarray, R: np.ndarray, iters: int = 15) -> np.ndarray:
        """Joint vector (6,) placing the TCP at ``pos`` (3,) with orientation ``R`` (3, 3)."""
        env, m, d = self.env, self.env.model, self._scratch
        d.qpos[:] = env.data.qpos
        q = q0.copy()
        lam2 = self.damping ** 2
        for _ in range(iters):
            d.qpos[env.arm_qadr] = q
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            cur_p = d.site_xpos[env.tcp_site]
            cur_R = d.site_xmat[env.tcp_site].reshape(3, 3)
            e = np.empty(6)
            e[:3] = pos - cur_p
            e[3:] = 0.5 * sum(np.cross(cur_R[:, i], R[:, i]) for i in range(3))
            if np.linalg.norm(e[:3]) < 1e-4 and np.linalg.norm(e[3:]) < 1e-3:
                break
            mujoco.mj_jacSite(m, d, self._jac[:3], self._jac[3:], env.tcp_site)
            J = self._jac[:, env.arm_dadr]
            dq = J.T @ np.linalg.solve(J @ J.T + lam2 * np.eye(6), e)
            n = np.linalg.norm(dq)
            if n > 0.5:
                dq *= 0.5 / n
            q = np.clip(q + dq, ur5.JOINT_RANGES[:, 0], ur5.JOINT_RANGES[:, 1])
        return q

    # ------------------------------------------------------------------ plan
    def reset(self, env=None, obs=None) -> None:
        if env is not None:
            self.env = env
        env = self.env
        self.q_cmd = env.data.qpos[env.arm_qadr].copy()
        self.p_cmd = env.tcp_position()
        R = env.data.site_xmat[env.tcp_site].reshape(3, 3)
        self.yaw_cmd = math.atan2(R[1, 0], R[0, 0])
        self.grip = 0.0
        self.retries = 0
        self._last_t = env.t - 1
        self._enter("approach")

    def _enter(self, phase: str) -> None:
        self.phase, self.phase_steps = phase, 0

    def _grasp_yaw(self) -> float:
        env = self.env
        _, yaw = env.object_pose(env.fruit)
        spec = props.FRUITS[env.fruit]
        if env.fruit == "banana":
            yaw += math.pi / 2          # fingers across the middle segment
        elif env.fruit in ("orange", "apple"):
            yaw = self.yaw_cmd          # round: keep the current yaw
        period = spec.grasp_symmetry    # choose the equivalent grasp closest to the current yaw
        k = round((self.yaw_cmd - yaw) / period)
        return yaw + k * period

    def _waypoint(self) -> tuple[np.ndarray, float, float]:
        """(TCP target (3,), yaw, gripper) of the current phase."""
        env = self.env
        fp, _ = env.object_pose(env.fruit)
        cp, _ = env.object_pose(env.container)
        spec_f, spec_c = props.FRUITS[env.fruit], props.CONTAINERS[env.container]
        grasp_z = max(fp[2], MIN_TCP_Z)
        if self.phase in ("approach", "descend", "grasp"):
            if self.phase == "approach" or not hasattr(self, "grasp_xy"):
                self.grasp_xy, self.grasp_yaw = fp[:2].copy(), self._grasp_yaw()
            z = {"approach": SAFE_Z, "descend": grasp_z, "grasp": grasp_z}[self.phase]
            return np.array([*self.grasp_xy, z]), self.grasp_yaw, float(self.phase == "grasp")
        if self.phase == "lift":
            return np.array([*self.grasp_xy, CARRY_Z]), self.grasp_yaw, 1.0
        place_z = cp[2] + spec_c.floor_z + spec_f.rest_z + 0.025
        if self.phase == "carry":
            return np.array([cp[0], cp[1], CARRY_Z]), self.grasp_yaw, 1.0
        if self.phase == "place":
            return np.array([cp[0], cp[1], place_z]), self.grasp_yaw, 1.0
        if self.phase == "release":
            return np.array([cp[0], cp[1], place_z]), self.grasp_yaw, 0.0
        return np.array([cp[0], cp[1], CARRY_Z + 0.04]), self.grasp_yaw, 0.0   # retreat

    def _advance(self, reached: bool, err: float) -> None:
        env, p, n = self.env, self.phase, self.phase_steps
        fp, _ = env.object_pose(env.fruit)
        if p == "approach" and reached and err < 0.015:
            self._enter("descend")
        elif p == "descend" and reached and err < 0.008 or p == "descend" and n > 15:
            self._enter("grasp")
        elif p == "grasp" and n >= 4:
            self._enter("lift")
        elif p == "lift" and reached and err < 0.02:
            if fp[2] < 0.05 and self.retries < self.max_retries:   # grasp failed: retry
                self.retries += 1
                self.grip = 0.0
                self._enter("approach")
            else:
                self._enter("carry")
        elif p == "carry" and reached and err < 0.015:
            self._enter("place")
        elif p == "place" and reached and err < 0.01 or p == "place" and n > 12:
            self._enter("release")
        elif p == "release" and n >= 3:
            self._enter("retreat")

    # ------------------------------------------------------------------ act
    def act(self, obs=None) -> np.ndarray:
        """(7,) float32 action: joint targets for the next commanded tool pose + gripper."""
        env = self.env
        if self.phase is None or env.t <= self._last_t:   # a new episode without reset()
            self.reset()
        self._last_t = env.t
        target, yaw, grip = self._waypoint()
        dt = 1.0 / env.cfg.control_hz
        delta = target - self.p_cmd
        dist = float(np.linalg.norm(delta))
        step = self.speed * dt
        self.p_cmd = target.copy() if dist <= step else self.p_cmd + delta * (step / dist)
        dyaw = _wrap(yaw - self.yaw_cmd)
        self.yaw_cmd += float(np.clip(dyaw, -self.yaw_speed * dt, self.yaw_speed * dt))
        self.q_cmd = self.ik(self.q_cmd, self.p_cmd, tool_down_matrix(self.yaw_cmd))
        reached = dist <= step and abs(dyaw) < 0.05
        err = float(np.linalg.norm(env.tcp_position() - target))
        self.phase_steps += 1
        self._advance(reached, err)
        return np.concatenate([self.q_cmd, [grip]]).astype(np.float32)

    def step_info(self) -> dict:
        return {"phase": self.phase}


def rollout(env, agent, seed: int, max_steps: int | None = None, record: bool = True,
            noise=None) -> dict:
    """Run one episode of ``agent`` in ``env`` from ``env.reset(seed)``.

    ``noise``: an optional :class:`~leapbot_lite.sim.dart.ActionNoise`; when enabled, the env
    executes the noisy action while ``actions`` records the agent's own (DART demonstrations),
    ``meta["noisy_steps"]`` counts the perturbed steps and ``meta["forced_miss"]`` is 1 when
    the first grasp was pushed aside (``ActionNoise.miss_p``; needs the expert's phase).

    Returns arrays ``third``/``wrist`` (T, S, S, 3) uint8 (only when ``record``), ``proprio``
    (T, 7), ``actions`` (T, 7), ``qpos`` (T, nq), ``tcp`` (T, 3) - row t is the observation
    before action t - plus ``agent_info`` (list) and ``meta`` (dict).
    """
    max_steps = env.cfg.max_steps if max_steps is None else int(max_steps)
    images = record or getattr(agent, "needs_images", True)
    obs = env.reset(seed, images=images)
    agent.reset(env, obs)
    keys = ("third", "wrist") if record else ()
    rows = {k: [] for k in (*keys, "proprio", "actions", "qpos", "tcp")}
    agent_info, info, done = [], {"success": False, "failure_reason": None}, False
    push = noise.episode(seed) if noise is not None and noise.enabled else None
    noisy = 0
    for _ in range(max_steps):
        for k in keys:
            rows[k].append(obs[k])
        rows["proprio"].append(obs["proprio"])
        rows["qpos"].append(obs["qpos"])
        rows["tcp"].append(env.tcp_position().astype(np.float32))
        a = np.asarray(agent.act(obs), dtype=np.float32)
        rows["actions"].append(a)
        info_t = {}
        if hasattr(agent, "step_info"):
            info_t = agent.step_info()
            agent_info.append(info_t)
        if push is not None:
            executed = push(a, info_t.get("phase"))
            noisy += push.on
        else:
            executed = a
        obs, _, done, info = env.step(executed, images=images)
        if done:
            break
    reason = info["failure_reason"]
    if not done and not info["success"]:
        reason = "timeout"
    ep = {k: np.stack(v) for k, v in rows.items()}
    ep["agent_info"] = agent_info
    ep["meta"] = {"instruction": env.instruction, "success": bool(info["success"]),
                  "failure_reason": reason, "seed": int(seed), "perturbation": dict(env.perturb),
                  "model_signature": env.model_signature(), "control_hz": env.cfg.control_hz,
                  "steps": len(rows["actions"])}
    if push is not None:
        ep["meta"]["noisy_steps"] = int(noisy)
        ep["meta"]["forced_miss"] = int(push.missed)
    return ep

