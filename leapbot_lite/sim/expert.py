"""Scripted expert: an IK state machine acting through the 7-D action interface, and ``rollout``.

Phases: approach (above the fruit) -> descend -> grasp -> lift -> carry (above the container)
-> place (lower) -> release -> retreat. Each control step moves a commanded tool pose towards
the phase's waypoint (speed-capped), turns it into joint targets by damped least-squares IK on
the TCP site (``dq = Jᵀ (J Jᵀ + λ² I)⁻¹ e``, position + orientation error, tool pointing down),
and sends ``[q_target (6), gripper]``. The expert reads the simulator state (privileged) but
acts only through ``env.step(action)``. A failed grasp (fruit not lifted) is retried.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from leapbot_lite.sim import props, ur5

SAFE_Z, CARRY_Z = 0.13, 0.16      # TCP heights above the table (m)
MIN_TCP_Z = ur5.FINGER_TIP - ur5.TCP_OFFSET + 0.006   # fingertips 6 mm above the table


# phase -> (next phase, TCP error (m) that ends it once its waypoint is reached, step limit)
_NEXT = {"approach": ("descend", 0.015, None), "descend": ("grasp", 0.008, 15),
         "grasp": ("lift", None, 3), "lift": ("carry", 0.02, None),
         "carry": ("place", 0.015, None), "place": ("release", 0.01, 12),
         "release": ("retreat", None, 2)}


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
            e = np.concatenate([pos - cur_p,
                                0.5 * sum(np.cross(cur_R[:, i], R[:, i]) for i in range(3))])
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
        place_z = cp[2] + spec_c.floor_z + spec_f.rest_z + 0.025
        z, grip = {"approach": (SAFE_Z, 0.0), "descend": (grasp_z, 0.0), "grasp": (grasp_z, 1.0),
                   "lift": (CARRY_Z, 1.0), "carry": (CARRY_Z, 1.0), "place": (place_z, 1.0),
                   "release": (place_z, 0.0), "retreat": (CARRY_Z + 0.04, 0.0)}[self.phase]
        if self.phase == "approach" or (self.phase in ("descend", "grasp")
                                        and not hasattr(self, "grasp_xy")):
            self.grasp_xy, self.grasp_yaw = fp[:2].copy(), self._grasp_yaw()
        xy = self.grasp_xy if self.phase in ("approach", "descend", "grasp", "lift") else cp[:2]
        return np.array([*xy, z]), self.grasp_yaw, grip

    def _advance(self, reached: bool, err: float) -> None:
        """Next phase once the waypoint is reached within the phase's TCP error, or after its
        step limit; a failed grasp (fruit not lifted) goes back to ``approach``."""
        if self.phase not in _NEXT:   # retreat
            return
        nxt, tol, limit = _NEXT[self.phase]
        if not (tol is not None and reached and err < tol
                or limit is not None and self.phase_steps > limit):
            return
        if self.phase == "lift" and self.retries < self.max_retries:
            fp, _ = self.env.object_pose(self.env.fruit)
            if fp[2] < 0.05:
                self.retries += 1
                nxt = "approach"
        self._enter(nxt)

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
    and ``meta["noisy_steps"]`` counts the perturbed steps.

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
        for k in (*keys, "proprio", "qpos"):
            rows[k].append(obs[k])
        rows["tcp"].append(env.tcp_position().astype(np.float32))
        a = np.asarray(agent.act(obs), dtype=np.float32)
        rows["actions"].append(a)
        if hasattr(agent, "step_info"):
            agent_info.append(agent.step_info())
        executed = a if push is None else push(a)
        noisy += push is not None and push.on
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
    return ep

