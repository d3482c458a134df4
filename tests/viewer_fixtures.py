"""A small stand-in world and episode for the viewer's tests.

``toy_arm_model()`` is a three-link arm on a table with a free cube, using every geom type the
viewer converts (plane, box, sphere, capsule, cylinder, ellipsoid, mesh) and two cameras named
``third`` and ``wrist`` like the real world's. ``synthetic_episode(model, T)`` returns a dict with
the keys of the episode file format (``third``, ``wrist``, ``proprio``, ``actions``, ``qpos``,
``tcp``, ``meta``) whose joints follow smooth sinusoids, so a viewer shows motion.

Nothing here is the real UR5 world (``leapbot_lite.sim``). ``synthetic_plan`` (predicted tool
paths) lives in ``leapbot_lite.viewer.bench``, which the benchmark and the README screenshot use.
"""

from __future__ import annotations

import hashlib

import numpy as np

TOY_ARM_XML = """
<mujoco model="toy_arm">
  <asset>
    <material name="table_mat" rgba="0.55 0.4 0.25 1"/>
    <mesh name="wedge" vertex="0 0 0  0.06 0 0  0 0.06 0  0 0 0.06"/>
  </asset>
  <worldbody>
    <light pos="0 0 2" dir="0 0 -1"/>
    <geom name="floor" type="plane" size="1.5 1.5 0.05" rgba="0.85 0.85 0.9 1"/>
    <geom name="table" type="box" size="0.4 0.4 0.02" pos="0.45 0 0.2" material="table_mat"/>
    <camera name="third" pos="1.4 -1.0 1.0" xyaxes="0.58 0.81 0 -0.35 0.25 0.9" fovy="45"/>
    <body name="base" pos="0 0 0.22">
      <geom name="base_cyl" type="cylinder" size="0.08 0.04" rgba="0.2 0.2 0.25 1"/>
      <body name="link1" pos="0 0 0.05">
        <joint name="j1" type="hinge" axis="0 0 1" range="-3.14 3.14"/>
        <geom name="link1_cap" type="capsule" fromto="0 0 0 0 0 0.3" size="0.045"
              rgba="0.2 0.45 0.8 1"/>
        <body name="link2" pos="0 0 0.3">
          <joint name="j2" type="hinge" axis="0 1 0" range="-2 2"/>
          <geom name="link2_cap" type="capsule" fromto="0 0 0 0.3 0 0" size="0.04"
                rgba="0.2 0.45 0.8 1"/>
          <body name="link3" pos="0.3 0 0">
            <joint name="j3" type="hinge" axis="0 1 0" range="-2 2"/>
            <geom name="link3_ell" type="ellipsoid" size="0.12 0.035 0.035" pos="0.1 0 0"
                  rgba="0.9 0.6 0.1 1"/>
            <geom name="tip" type="sphere" size="0.03" pos="0.22 0 0" rgba="0.8 0.1 0.1 1"/>
            <geom name="tip_mesh" type="mesh" mesh="wedge" pos="0.2 0 0.03"
                  rgba="0.3 0.8 0.3 1"/>
            <site name="tcp" pos="0.22 0 0"/>
            <camera name="wrist" pos="0.15 0 0.06" xyaxes="0 -1 0 0 0 1" fovy="60"/>
          </body>
        </body>
      </body>
    </body>
    <body name="cube" pos="0.5 0.1 0.25">
      <freejoint name="cube_free"/>
      <geom name="cube_geom" type="box" size="0.025 0.025 0.025" rgba="0.9 0.2 0.2 1"/>
    </body>
    <geom name="collision_only" type="box" size="0.05 0.05 0.05" pos="0 0.5 0.3" group="3"
          rgba="1 0 1 1"/>
  </worldbody>
</mujoco>
"""


def toy_arm_model():
    """The stand-in ``mujoco.MjModel`` (nq = 3 hinges + 7 free-joint = 10)."""
    import mujoco

    return mujoco.MjModel.from_xml_string(TOY_ARM_XML)


def toy_arm_signature() -> str:
    """A stable signature of the stand-in model (hash of its XML), as ``env.model_signature()``."""
    return hashlib.sha256(TOY_ARM_XML.encode()).hexdigest()[:16]


def synthetic_episode(model, steps: int = 40, image_size: int = 32, seed: int = 0,
                      signature: str | None = None, instruction: str = "pick up the red cube",
                      success: bool = True) -> dict:
    """An episode dict with the episode-format keys for ``model`` (joint sinusoids, noise images).

    ``qpos (T, nq)``, ``tcp (T, 3)``, ``third``/``wrist`` ``(T, S, S, 3) uint8``, ``meta`` dict.
    """
    import mujoco

    rng = np.random.default_rng(seed)
    data = mujoco.MjData(model)
    t = np.arange(steps, dtype=np.float64)
    qpos = np.tile(model.qpos0.astype(np.float64), (steps, 1))
    hinges = [j for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE]
    for k, j in enumerate(hinges):
        qpos[:, model.jnt_qposadr[j]] = 0.6 * np.sin(2 * np.pi * t / max(steps, 2) + k)
    tcp = np.zeros((steps, 3))
    site = 0 if model.nsite > 0 else None
    for i in range(steps):
        data.qpos[:] = qpos[i]
        mujoco.mj_kinematics(model, data)
        tcp[i] = data.site_xpos[site] if site is not None else data.xpos[-1]
    base = rng.integers(0, 255, size=(image_size, image_size, 3))
    frames = [(base + 5 * i) % 255 for i in range(steps)]
    third = np.stack(frames).astype(np.uint8)
    wrist = np.flip(third, axis=2).copy()
    nu = 7
    return {
        "third": third,
        "wrist": wrist,
        "proprio": np.zeros((steps, 7), np.float32),
        "actions": rng.normal(size=(steps, nu)).astype(np.float32),
        "qpos": qpos.astype(np.float32),
        "tcp": tcp.astype(np.float32),
        "meta": {
            "instruction": instruction,
            "success": success,
            "failure_reason": None if success else "timeout",
            "seed": seed,
            "perturbation": {},
            "model_signature": signature if signature is not None else toy_arm_signature(),
            "control_hz": 10,
            "format_version": 1,
        },
    }


def write_dataset(directory, model, n: int = 3, steps: int = 20, image_size: int = 32,
                  signature: str | None = None):
    """Write ``n`` synthetic episodes + manifest in the data package's format; returns the path."""
    from pathlib import Path

    from leapbot_lite.data.episodes import (
        episode_filename,
        new_manifest,
        write_episode,
        write_manifest,
    )

    directory = Path(directory)
    signature = signature if signature is not None else toy_arm_signature()
    manifest = new_manifest({"generator": "tests.viewer_fixtures.synthetic_episode"}, signature)
    for i in range(n):
        ep = synthetic_episode(model, steps=steps, image_size=image_size, seed=i,
                               signature=signature, success=(i % 2 == 0),
                               instruction=f"put fruit {i} in the bowl")
        info = write_episode(directory / episode_filename(i), ep)
        meta = ep["meta"]
        manifest["episodes"].append(dict(
            index=i, file=episode_filename(i), seed=i, steps=steps, success=meta["success"],
            failure_reason=meta["failure_reason"], instruction=meta["instruction"], **info))
    write_manifest(directory, manifest)
    return directory


def write_world_episode(path, steps: int, seed: int = 0) -> dict:
    """A ``steps``-step expert episode of the real toy world (``leapbot_lite.sim``) written to
    ``path`` in the episode format; returns the episode dict."""
    from leapbot_lite.data.episodes import write_episode
    from leapbot_lite.sim import Expert, WorldConfig, make_env, rollout

    env = make_env(WorldConfig.preset("toy"))
    ep = rollout(env, Expert(env), seed=seed, max_steps=steps)
    write_episode(path, ep)
    return ep
