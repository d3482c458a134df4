"""Tool-frame kinematics of the arm: the tool-down frame, forward kinematics of a tool pose and
damped least-squares inverse kinematics.

The expert commands tool poses (TCP position + yaw, tool pointing down) and turns each into
joint targets by IK; a policy whose actions are tool targets (``PolicyConfig.actions = "tool"``)
is executed the same way, so both act through the same 7-D joint interface of the env.

Symbols: ``q (6,)`` arm joints (rad); ``p (3,)`` TCP position (m, world frame); ``psi`` the tool's
yaw (rad, fingers along ``(cos psi, sin psi)``); a tool target row is
``[p (3), cos psi, sin psi, gripper]`` (6,).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from leapbot_lite.sim import ur5

TOOL_DIM = 6   # [x, y, z, cos psi, sin psi, gripper]


def tool_down_matrix(yaw: float) -> np.ndarray:
    """(3, 3) tool orientation: z down, fingers (x) along ``yaw``."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])


def solve_ik(env, data: mujoco.MjData, jac: np.ndarray, q0: np.ndarray, pos: np.ndarray,
             R: np.ndarray, damping: float = 0.02, iters: int = 15) -> np.ndarray:
    """Joint vector (6,) placing the TCP at ``pos`` (3,) with orientation ``R`` (3, 3), by
    damped least squares from ``q0``: ``dq = Jᵀ (J Jᵀ + λ² I)⁻¹ e`` (position + orientation
    error), each step at most 0.5 rad, within the joint ranges. ``data`` is a scratch
    ``MjData`` of ``env.model`` and ``jac`` a ``(6, nv)`` buffer."""
    m = env.model
    data.qpos[:] = env.data.qpos
    q = q0.copy()
    lam2 = damping ** 2
    for _ in range(iters):
        data.qpos[env.arm_qadr] = q
        mujoco.mj_kinematics(m, data)
        mujoco.mj_comPos(m, data)
        cur_p = data.site_xpos[env.tcp_site]
        cur_R = data.site_xmat[env.tcp_site].reshape(3, 3)
        e = np.empty(6)
        e[:3] = pos - cur_p
        e[3:] = 0.5 * sum(np.cross(cur_R[:, i], R[:, i]) for i in range(3))
        if np.linalg.norm(e[:3]) < 1e-4 and np.linalg.norm(e[3:]) < 1e-3:
            break
        mujoco.mj_jacSite(m, data, jac[:3], jac[3:], env.tcp_site)
        J = jac[:, env.arm_dadr]
        dq = J.T @ np.linalg.solve(J @ J.T + lam2 * np.eye(6), e)
        n = np.linalg.norm(dq)
        if n > 0.5:
            dq *= 0.5 / n
        q = np.clip(q + dq, ur5.JOINT_RANGES[:, 0], ur5.JOINT_RANGES[:, 1])
    return q


def tool_targets(env, joint_actions: np.ndarray) -> np.ndarray:
    """Joint-space actions ``(N, 7)`` (6 joint targets + gripper) -> tool targets ``(N, 6)``:
    the TCP position and yaw that each joint target puts the tool at (forward kinematics), and
    the gripper command. Identical rows are computed once."""
    a = np.asarray(joint_actions, dtype=np.float64).reshape(-1, 7)
    uniq, inverse = np.unique(a[:, :6], axis=0, return_inverse=True)
    d = mujoco.MjData(env.model)
    d.qpos[:] = env.data.qpos
    out = np.empty((len(uniq), 5))
    for i, q in enumerate(uniq):
        d.qpos[env.arm_qadr] = q
        mujoco.mj_kinematics(env.model, d)
        R = d.site_xmat[env.tcp_site].reshape(3, 3)
        out[i, :3] = d.site_xpos[env.tcp_site]
        # the fingers' direction in the table plane: the tool-down frame's first column
        out[i, 3:] = R[0, 0], R[1, 0]
    tool = np.concatenate([out[inverse.reshape(-1)], a[:, 6:]], axis=1)
    return tool.astype(np.float32)


class ToolController:
    """Tool targets -> joint targets by IK, each solved from the previous solution (the first
    from the arm's current joints), as the expert chains its own commands."""

    def __init__(self, env, first_iters: int = 60, iters: int = 15):
        self.env, self.first_iters, self.iters = env, first_iters, iters
        self._data = mujoco.MjData(env.model)
        self._jac = np.zeros((6, env.model.nv))

    def joint_targets(self, q0: np.ndarray, tool: np.ndarray) -> np.ndarray:
        """``q0 (6,)`` current joints, ``tool (H, 6)`` -> joint actions ``(H, 7)`` float32."""
        tool = np.asarray(tool, dtype=np.float64)
        q, out = np.asarray(q0, dtype=np.float64).copy(), []
        for k, row in enumerate(tool):
            yaw = math.atan2(row[4], row[3])
            q = solve_ik(self.env, self._data, self._jac, q, row[:3], tool_down_matrix(yaw),
                         iters=self.first_iters if k == 0 else self.iters)
            out.append(np.r_[q, np.clip(row[5], 0.0, 1.0)])
        return np.asarray(out, dtype=np.float32)
