"""The UR5e arm and a parallel-jaw gripper, built in code from primitives (fully offline).

Kinematics, joint ranges, inertias and actuator gains follow MuJoCo Menagerie's
``universal_robots_ur5e`` (see ``shared/reference/sim-and-viewer.md`` §3.2): the world frame of
the arm is the UR DH base frame, so :func:`dh_fk` (the published UR5e DH table, §3.1) predicts
the ``flange`` site pose of the MuJoCo model up to Menagerie's ~1 mm rounding of the link
lengths. The gripper is a simplified Robotiq 2F-85: two fingers on slide joints (0-42.5 mm
each, 85 mm stroke) coupled by a joint equality and driven by one position actuator on a fixed
tendon; pads use grasp-friendly contact settings (condim 4, high friction, priority, stiff
``solref``), the world uses an elliptic cone with ``impratio=10`` (noslip iterations optional).

``robot="menagerie"`` asks for the official meshes through ``robot_descriptions`` /
``mujoco_menagerie``; offline this fails at once with a :class:`ConfigError` that names the
built-in model.
"""

from __future__ import annotations

import math

import numpy as np

from leapbot_lite.config import ConfigError, check

ARM_JOINTS = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint",
              "wrist_1_joint", "wrist_2_joint", "wrist_3_joint")
FINGER_JOINTS = ("finger_left", "finger_right")
# Menagerie keyframe "home": tool pointing straight down above the table.
HOME_QPOS = np.array([-1.5708, -1.5708, 1.5708, -1.5708, -1.5708, 0.0])
JOINT_RANGES = np.array([[-2 * math.pi, 2 * math.pi]] * 2 + [[-math.pi, math.pi]]
                        + [[-2 * math.pi, 2 * math.pi]] * 3)
FINGER_STROKE = 0.0425          # m per finger (85 mm total stroke, 2F-85)
TCP_OFFSET = 0.134              # m from the flange along the tool z axis (between the pads)
FINGER_TIP = 0.146              # m from the flange to the fingertips

# Published UR5e DH parameters (Universal Robots), theta offsets 0.
UR5E_DH = {
    "d": np.array([0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996]),
    "a": np.array([0.0, -0.425, -0.3922, 0.0, 0.0, 0.0]),
    "alpha": np.array([math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0]),
}

# Menagerie colours.
BLACK, JOINTGRAY, LINKGRAY, URBLUE = ("0.033 0.033 0.033 1", "0.278 0.278 0.278 1",
                                      "0.82 0.82 0.82 1", "0.49 0.678 0.8 1")


def dh_fk(q: np.ndarray, tcp_offset: float = 0.0) -> np.ndarray:
    """UR5e forward kinematics from the published DH table.

    q: (6,) joint angles (rad). Returns the (4, 4) pose of the flange (or of a point
    ``tcp_offset`` m further along the tool z axis) in the robot base frame.
    """
    q = np.asarray(q, dtype=np.float64)
    check(q.shape == (6,), "q", "shape (6,)", q.shape)
    T = np.eye(4)
    for i in range(6):
        ct, st = math.cos(q[i]), math.sin(q[i])
        ca, sa = math.cos(UR5E_DH["alpha"][i]), math.sin(UR5E_DH["alpha"][i])
        a, d = UR5E_DH["a"][i], UR5E_DH["d"][i]
        A = np.array([[ct, -st * ca, st * sa, a * ct],
                      [st, ct * ca, -ct * sa, a * st],
                      [0.0, sa, ca, d],
                      [0.0, 0.0, 0.0, 1.0]])
        T = T @ A
    if tcp_offset:
        T[:3, 3] += T[:3, 2] * tcp_offset
    return T


def _cap(name, size, pos, quat=None, rgba=LINKGRAY):
    q = f' quat="{quat}"' if quat else ""
    return (f'<geom name="{name}" type="capsule" size="{size}" pos="{pos}"{q} rgba="{rgba}" '
            f'class="arm"/>')


def arm_bodies_xml() -> str:
    """The six UR5e links (Menagerie bodies, inertias, joints) with capsule geometry.

    The gripper is inserted at the ``flange`` frame (Menagerie's ``attachment_site``).
    """
    return f"""
    <body name="base" quat="0 0 0 -1" childclass="ur5e">
      <inertial mass="4.0" pos="0 0 0" diaginertia="0.00443333156 0.00443333156 0.0072"/>
      <geom name="base_geom" type="cylinder" size="0.075 0.045" pos="0 0 0.045" rgba="{BLACK}"
            class="arm"/>
      <body name="shoulder_link" pos="0 0 0.163" gravcomp="1">
        <inertial mass="3.7" pos="0 0 0" diaginertia="0.0102675 0.0102675 0.00666"/>
        <joint name="shoulder_pan_joint" class="size3" axis="0 0 1"/>
        {_cap("shoulder_geom", "0.06 0.06", "0 0 -0.04", rgba=URBLUE)}
        <body name="upper_arm_link" pos="0 0.138 0" quat="1 0 1 0" gravcomp="1">
          <inertial mass="8.393" pos="0 0 0.2125" diaginertia="0.133886 0.133886 0.0151074"/>
          <joint name="shoulder_lift_joint" class="size3"/>
          {_cap("upper_arm_joint_geom", "0.06 0.06", "0 -0.04 0", "1 1 0 0", URBLUE)}
          {_cap("upper_arm_geom", "0.05 0.2", "0 0 0.2")}
          <body name="forearm_link" pos="0 -0.131 0.425" gravcomp="1">
            <inertial mass="2.275" pos="0 0 0.196" diaginertia="0.0311796 0.0311796 0.004095"/>
            <joint name="elbow_joint" class="size3_limited"/>
            {_cap("forearm_joint_geom", "0.055 0.06", "0 0.08 0", "1 1 0 0", URBLUE)}
            {_cap("forearm_geom", "0.038 0.19", "0 0 0.2")}
            <body name="wrist_1_link" pos="0 0 0.392" quat="1 0 1 0" gravcomp="1">
              <inertial mass="1.219" pos="0 0.127 0" diaginertia="0.0025599 0.0025599 0.0021942"/>
              <joint name="wrist_1_joint" class="size1"/>
              {_cap("wrist_1_geom", "0.04 0.07", "0 0.05 0", "1 1 0 0", URBLUE)}
              <body name="wrist_2_link" pos="0 0.127 0" gravcomp="1">
                <inertial mass="1.219" pos="0 0 0.1" diaginertia="0.0025599 0.0025599 0.0021942"/>
                <joint name="wrist_2_joint" axis="0 0 1" class="size1"/>
                {_cap("wrist_2_geom", "0.04 0.06", "0 0 0.04", rgba=JOINTGRAY)}
                {_cap("wrist_2b_geom", "0.04 0.04", "0 0.02 0.1", "1 1 0 0", URBLUE)}
                <body name="wrist_3_link" pos="0 0 0.1" gravcomp="1">
                  <inertial mass="0.1889" pos="0 0.0771683 0" quat="1 0 0 1"
                            diaginertia="0.000132134 9.90863e-05 9.90863e-05"/>
                  <joint name="wrist_3_joint" class="size1"/>
                  <geom name="wrist_3_geom" type="cylinder" size="0.04 0.02" pos="0 0.08 0"
                        quat="1 1 0 0" rgba="{JOINTGRAY}" class="arm"/>
                  <body name="gripper" pos="0 0.1 0" quat="-1 1 0 0" gravcomp="1">
                    {gripper_xml()}
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>"""


def _finger_xml(side: str, sign: int) -> str:
    """One finger: a slide joint along ``sign`` x and its pad (the two are mirror images)."""
    x = f"{sign * 0.006:g}"
    return f"""      <body name="finger_{side}_body" pos="0 0 0.07" gravcomp="1">
        <joint name="finger_{side}" type="slide" axis="{sign} 0 0" range="0 {FINGER_STROKE}"
               class="finger"/>
        <inertial mass="0.04" pos="{x} 0 0.038" diaginertia="2e-5 2e-5 5e-6"/>
        <geom name="pad_{side}" type="box" size="0.006 0.011 0.038" pos="{x} 0 0.038"
              class="pad"/>
      </body>"""


def gripper_xml() -> str:
    """Palm, two coupled fingers, the ``flange``/``tcp`` sites and the wrist camera.

    Gripper frame = flange frame: +z is the tool axis, the fingers slide along +/-x.
    """
    return f"""
      <site name="flange" pos="0 0 0" size="0.005" rgba="1 0 0 0" group="4"/>
      <site name="tcp" pos="0 0 {TCP_OFFSET}" size="0.006" rgba="1 0.2 0.2 0" group="4"/>
      <inertial mass="0.6" pos="0 0 0.04" diaginertia="0.0008 0.0008 0.0006"/>
      <geom name="coupling" type="cylinder" size="0.037 0.01" pos="0 0 0.01" rgba="{BLACK}"
            class="arm"/>
      <geom name="palm" type="box" size="0.05 0.024 0.025" pos="0 0 0.045" rgba="0.16 0.16 0.17 1"
            class="arm"/>
      <camera name="wrist" pos="0 -0.07 0.035" xyaxes="1 0 0 0 -0.94 0.342" fovy="80"/>
{_finger_xml("left", -1)}
{_finger_xml("right", 1)}"""


def robot_defaults_xml(contact_timeconst: float = 0.004) -> str:
    """Default classes: Menagerie actuator gains (kp/kv 2000/400 and 500/100), pads, fingers.

    ``contact_timeconst``: pad ``solref`` time constant (>= 2 physics timesteps)."""
    return f"""
    <default class="ur5e">
      <joint axis="0 1 0" range="-6.28319 6.28319" armature="0.1"/>
      <general gaintype="fixed" biastype="affine" ctrlrange="-6.2831 6.2831" gainprm="2000"
               biasprm="0 -2000 -400" forcerange="-150 150"/>
      <default class="size3">
        <default class="size3_limited">
          <joint range="-3.1415 3.1415"/>
          <general ctrlrange="-3.1415 3.1415"/>
        </default>
      </default>
      <default class="size1">
        <general gainprm="500" biasprm="0 -500 -100" forcerange="-28 28"/>
      </default>
      <default class="arm">
        <geom contype="1" conaffinity="1" condim="3" friction="0.8 0.01 0.0001"/>
      </default>
      <default class="finger">
        <joint damping="8" armature="0.01" limited="true"/>
      </default>
      <default class="pad">
        <geom contype="1" conaffinity="1" condim="4" friction="1.6 0.03 0.001" priority="1"
              solref="{contact_timeconst:g} 1" solimp="0.95 0.99 0.001" rgba="0.12 0.12 0.12 1"/>
      </default>
    </default>"""


def robot_actuators_xml() -> str:
    """Six position servos (Menagerie ``general`` gains) + the gripper on the finger tendon."""
    arm = "\n".join(
        f'    <general name="{j.replace("_joint", "")}" joint="{j}" class="{c}"/>'
        for j, c in zip(ARM_JOINTS, ("size3", "size3", "size3_limited", "size1", "size1",
                                     "size1")))
    return f"""
  <tendon>
    <fixed name="finger_split"><joint joint="finger_left" coef="1"/><joint joint="finger_right"
      coef="1"/></fixed>
  </tendon>
  <equality>
    <joint name="finger_coupling" joint1="finger_left" joint2="finger_right"
           polycoef="0 1 0 0 0" solref="0.01 1"/>
  </equality>
  <actuator>
{arm}
    <position name="gripper" tendon="finger_split" kp="350" ctrlrange="0 {2 * FINGER_STROKE}"
              forcerange="-25 25"/>
  </actuator>
  <contact>
    <exclude body1="gripper" body2="finger_left_body"/>
    <exclude body1="gripper" body2="finger_right_body"/>
    <exclude body1="finger_left_body" body2="finger_right_body"/>
    <exclude body1="wrist_3_link" body2="gripper"/>
  </contact>"""


def gripper_ctrl(g: float) -> float:
    """Action gripper value in [0, 1] (1 = closed) -> tendon target length (m)."""
    return 2 * FINGER_STROKE * (1.0 - float(np.clip(g, 0.0, 1.0)))


def menagerie_ur5e_xml() -> str:
    """The official Menagerie UR5e MJCF path, if it can be obtained (needs network/cache)."""
    errors = []
    for mod in ("robot_descriptions.ur5e_mj_description", "mujoco_menagerie"):
        try:
            m = __import__(mod, fromlist=["x"])
        except Exception as e:  # noqa: BLE001 - any failure means: not available offline
            errors.append(f"{mod}: {type(e).__name__}: {e}")
            continue
        path = getattr(m, "MJCF_PATH", None)
        if path:
            return str(path)
        errors.append(f"{mod}: no MJCF_PATH")
    raise ConfigError(
        "robot: expected 'builtin' (the UR5e built in code from primitives, "
        "leapbot_lite.sim.ur5) because the Menagerie meshes are not available offline, got "
        f"'menagerie' ({'; '.join(errors)[:300]})")
