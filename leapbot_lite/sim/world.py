"""Assembly of the whole scene MJCF: options, materials, table, lights, cameras, arm and props.

Frames: world z up, table top at z = 0, the UR5e base at the origin (its DH base frame is the
world frame), the workspace in front of the robot along +y. Materials for the ``background``
perturbation are declared here once so an episode switches ``geom_matid`` without recompiling.
"""

from __future__ import annotations

import numpy as np

from leapbot_lite.sim import props, ur5

THIRD_CAMERA_POS = np.array([0.0, 1.12, 0.62])
THIRD_CAMERA_TARGET = np.array([-0.1, 0.4, 0.04])
TABLE_CENTRE, TABLE_HALF = np.array([-0.05, 0.38]), np.array([0.7, 0.55])
TABLE_MATERIALS = ("table_wood", "table_checker", "table_grid", "table_plain")
FLOOR_MATERIALS = ("floor_tiles", "floor_plain", "floor_gradient")


def look_at_xyaxes(pos: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Camera ``xyaxes`` (6,) looking from ``pos`` at ``target`` with world z up."""
    fwd = np.asarray(target, float) - np.asarray(pos, float)
    fwd /= np.linalg.norm(fwd)
    x = np.cross(fwd, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(x, fwd)
    return np.concatenate([x, y])


def look_at_quat(pos: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Camera quaternion (w, x, y, z) looking from ``pos`` at ``target`` (camera looks along -z)."""
    import mujoco

    x, y = np.split(look_at_xyaxes(pos, target), 2)
    R = np.stack([x, y, np.cross(x, y)], axis=1)
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, R.reshape(-1))
    return q


def _fmt(v) -> str:
    return " ".join(f"{float(x):.5g}" for x in v)


def scene_xml(timestep: float, noslip_iterations: int,
              fruits: tuple[str, ...], containers: tuple[str, ...]) -> str:
    """The complete MJCF string of the world."""
    tc = max(0.004, 2 * timestep)   # contact solref time constant: stiff, but >= 2 timesteps
    # Offscreen buffer: fixed (so the model signature does not depend on the image size), wide
    # enough for two 512 px views side by side (render.MultiViewRenderer).
    off = 1024
    cam_xy = look_at_xyaxes(THIRD_CAMERA_POS, THIRD_CAMERA_TARGET)
    (tx, ty), (hx, hy) = TABLE_CENTRE, TABLE_HALF
    legs = "".join(
        f'<geom name="table_leg{i}" type="box" size="0.03 0.03 0.37" '
        f'pos="{tx + sx * (hx - 0.06):.3f} {ty + sy * (hy - 0.06):.3f} -0.41" '
        'rgba="0.3 0.25 0.2 1" contype="0" conaffinity="0"/>'
        for i, (sx, sy) in enumerate(((1, 1), (1, -1), (-1, 1), (-1, -1))))
    fruit_bodies = "\n".join(props.fruit_xml(f) for f in fruits)
    container_bodies = "\n".join(props.container_xml(c) for c in containers)
    distractors = "\n".join(props.distractor_xml(i, d) for i, d in enumerate(props.DISTRACTORS))
    return f"""<mujoco model="leapbot_ur5_fruit_world">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{timestep}" integrator="implicitfast" cone="elliptic" impratio="10"
          noslip_iterations="{noslip_iterations}"/>
  <size memory="20M"/>
  <visual>
    <global offwidth="{off}" offheight="{off}" fovy="45"/>
    <quality shadowsize="2048" numslices="28" numstacks="16" numquads="4"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.45 0.45 0.45" specular="0.1 0.1 0.1"/>
    <map znear="0.01" zfar="20"/>
  </visual>
  <asset>
    <texture name="tex_wood" type="2d" builtin="flat" rgb1="0.62 0.47 0.32" rgb2="0.4 0.28 0.18"
             mark="random" random="0.25" markrgb="0.45 0.32 0.2" width="128" height="128"/>
    <texture name="tex_checker" type="2d" builtin="checker" rgb1="0.85 0.85 0.85"
             rgb2="0.25 0.25 0.3" width="128" height="128"/>
    <texture name="tex_grid" type="2d" builtin="checker" rgb1="0.2 0.45 0.3" rgb2="0.9 0.9 0.6"
             mark="edge" markrgb="0.05 0.05 0.05" width="128" height="128"/>
    <texture name="tex_plain" type="2d" builtin="flat" rgb1="0.75 0.75 0.78" width="16"
             height="16"/>
    <texture name="tex_tiles" type="2d" builtin="checker" rgb1="0.4 0.4 0.42" rgb2="0.3 0.3 0.32"
             width="256" height="256"/>
    <texture name="tex_gradient" type="2d" builtin="gradient" rgb1="0.8 0.6 0.4" rgb2="0.2 0.2 0.5"
             width="128" height="128"/>
    <texture name="skybox" type="skybox" builtin="gradient" rgb1="0.55 0.65 0.8"
             rgb2="0.15 0.15 0.2"
             width="64" height="64"/>
    <material name="table_wood" texture="tex_wood" texrepeat="3 3" reflectance="0.15"/>
    <material name="table_checker" texture="tex_checker" texrepeat="6 6" reflectance="0.15"/>
    <material name="table_grid" texture="tex_grid" texrepeat="8 8" reflectance="0.1"/>
    <material name="table_plain" texture="tex_plain" reflectance="0.2"/>
    <material name="floor_tiles" texture="tex_tiles" texrepeat="10 10" reflectance="0.2"/>
    <material name="floor_plain" texture="tex_plain" reflectance="0.1"/>
    <material name="floor_gradient" texture="tex_gradient" texrepeat="2 2" reflectance="0.1"/>
  </asset>
  <default>
    {ur5.robot_defaults_xml(tc)}
    <default class="fruit">
      <geom contype="1" conaffinity="1" condim="6" friction="1.0 0.02 0.002" solref="{tc:g} 1"
            solimp="0.95 0.99 0.001"/>
    </default>
    <default class="container">
      <geom contype="1" conaffinity="1" condim="3" friction="0.9 0.01 0.0001"/>
    </default>
  </default>
  <worldbody>
    <light name="key" pos="0.4 0.2 1.6" dir="-0.25 0.15 -1" diffuse="0.55 0.55 0.55"
           specular="0.2 0.2 0.2" castshadow="true"/>
    <light name="fill" pos="-0.8 1.4 1.2" dir="0.5 -0.6 -0.6" diffuse="0.25 0.25 0.25"
           specular="0 0 0" castshadow="false"/>
    <geom name="floor" type="plane" size="4 4 1" pos="0 0 -0.78" material="floor_tiles"
          rgba="0.8 0.8 0.8 1" contype="1" conaffinity="1"/>
    <geom name="table" type="box" size="{hx} {hy} 0.02" pos="{tx} {ty} -0.02"
          material="table_wood" rgba="0.95 0.95 0.95 1" contype="1" conaffinity="1"
          condim="3" friction="0.8 0.01 0.0001"/>
    {legs}
    <camera name="third" pos="{_fmt(THIRD_CAMERA_POS)}" xyaxes="{_fmt(cam_xy)}" fovy="52"/>
    <camera name="overview" pos="1.3 1.5 1.1" xyaxes="{_fmt(look_at_xyaxes([1.3, 1.5, 1.1],
                                                       [-0.05, 0.3, 0.15]))}" fovy="45"/>
    {ur5.arm_bodies_xml()}
    {fruit_bodies}
    {container_bodies}
    {distractors}
  </worldbody>
  {ur5.robot_actuators_xml()}
  <contact>
    <exclude body1="base" body2="world"/>
  </contact>
</mujoco>"""
