"""Cameras to pixels: a fast renderer for datasets and a "pretty" one for figures.

Fast mode (dataset generation, evaluation): one reused ``mujoco.Renderer`` per camera (scene and
GL context built once), shadows, reflections and skybox switched off, a small viewport, frames
written into preallocated buffers. Pretty mode keeps shadows and reflections (figures, the
notebook). ``MUJOCO_GL`` is chosen by :mod:`leapbot_lite.config` before mujoco is imported.
"""

from __future__ import annotations

import leapbot_lite.config  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)

import mujoco
import numpy as np

from leapbot_lite.config import check

RENDER_MODES = ("fast", "pretty")
# Tessellation of the built-in meshes (spheres, capsules, cylinders) baked into a GL context:
# on llvmpipe vertex work dominates at 64x64, so the fast mode uses coarse meshes.
FAST_QUALITY = {"numslices": 8, "numstacks": 4, "numquads": 1}


def _set_flags(scene: mujoco.MjvScene, mode: str) -> None:
    fast = mode == "fast"
    scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0 if fast else 1
    scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0 if fast else 1
    scene.flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = 0 if fast else 1


class CameraRenderer:
    """Renders named cameras of one model at ``(height, width)``.

    Holds one ``mujoco.Renderer`` per camera so each keeps its own scene; ``render(data, cam)``
    returns a uint8 ``(H, W, 3)`` array (a fresh copy unless ``out`` is given).
    """

    def __init__(self, model: mujoco.MjModel, height: int, width: int | None = None,
                 mode: str = "fast", cameras: tuple[str, ...] = ("third", "wrist")):
        check(mode in RENDER_MODES, "render_mode", f"one of {RENDER_MODES}", mode)
        width = height if width is None else width
        check(isinstance(height, int) and 8 <= height <= model.vis.global_.offheight, "height",
              f"an int in [8, offheight={model.vis.global_.offheight}]", height)
        check(isinstance(width, int) and 8 <= width <= model.vis.global_.offwidth, "width",
              f"an int in [8, offwidth={model.vis.global_.offwidth}]", width)
        self.model, self.height, self.width, self.mode = model, height, width, mode
        self._renderers: dict[str, mujoco.Renderer] = {}
        self._cam_ids = {}
        for cam in cameras:
            cid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, cam)
            check(cid >= 0, "camera", f"a camera of the model ({cameras})", cam)
            self._cam_ids[cam] = cid
        self._option = mujoco.MjvOption()
        for g in range(6):
            self._option.geomgroup[g] = 1 if g < 3 else 0
            self._option.sitegroup[g] = 0

    def _renderer(self, cam: str) -> mujoco.Renderer:
        r = self._renderers.get(cam)
        if r is None:
            q = self.model.vis.quality
            saved = {k: getattr(q, k) for k in FAST_QUALITY}
            if self.mode == "fast":
                for k, v in FAST_QUALITY.items():
                    setattr(q, k, v)
            try:
                r = mujoco.Renderer(self.model, self.height, self.width)
            finally:
                for k, v in saved.items():
                    setattr(q, k, v)
            _set_flags(r.scene, self.mode)
            self._renderers[cam] = r
        return r

    def render(self, data: mujoco.MjData, cam: str, out: np.ndarray | None = None) -> np.ndarray:
        """uint8 (H, W, 3) image of camera ``cam`` for the state in ``data``."""
        r = self._renderer(cam)
        r.update_scene(data, camera=self._cam_ids[cam], scene_option=self._option)
        return r.render(out=out)

    def close(self) -> None:
        for r in self._renderers.values():
            r.close()
        self._renderers.clear()

    def __del__(self):  # pragma: no cover - best effort GL cleanup
        try:
            self.close()
        except Exception:  # noqa: BLE001
            pass
