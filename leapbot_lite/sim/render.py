"""Cameras to pixels: a fast renderer for datasets and a "pretty" one for figures.

Fast mode (datasets, evaluation): coarse meshes, no shadows, reflections or skybox; pretty
mode keeps them (figures, the notebook). ``MUJOCO_GL`` is chosen by :mod:`leapbot_lite.config`.
"""

from __future__ import annotations

import leapbot_lite.config  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)

import mujoco
import numpy as np

from leapbot_lite.config import check

RENDER_MODES = ("fast", "pretty")
# Baked into a GL context at creation: the tessellation of the built-in meshes and the
# multisampling of the offscreen buffer (the fast mode: coarse meshes, no MSAA).
FAST_QUALITY = {"numslices": 8, "numstacks": 4, "numquads": 1, "offsamples": 0}


def _with_quality(model: mujoco.MjModel, mode: str, make):
    """``make()`` with the ``fast`` mode's :data:`FAST_QUALITY` baked into the GL context it
    creates (the model's own values are restored afterwards)."""
    q = model.vis.quality
    saved = {k: getattr(q, k) for k in FAST_QUALITY}
    if mode == "fast":
        for k, v in FAST_QUALITY.items():
            setattr(q, k, v)
    try:
        return make()
    finally:
        for k, v in saved.items():
            setattr(q, k, v)


class _GLOwner:
    def __del__(self):  # pragma: no cover - best effort GL cleanup
        try:
            self.close()
        except Exception:  # noqa: BLE001
            pass


def _set_flags(scene: mujoco.MjvScene, mode: str) -> None:
    for flag in ("mjRND_SHADOW", "mjRND_REFLECTION", "mjRND_SKYBOX"):
        scene.flags[getattr(mujoco.mjtRndFlag, flag)] = 0 if mode == "fast" else 1


class MultiViewRenderer(_GLOwner):
    """All dataset views in one pass: one GL context, one scene, one viewport per camera side by
    side in a single offscreen buffer, one ``glReadPixels`` for all of them.

    ``render(data)`` -> dict camera -> uint8 (S, S, 3) (views of one preallocated buffer;
    copied unless ``copy=False``). Needs ``offwidth >= len(cameras) * S``.
    """

    def __init__(self, model: mujoco.MjModel, size: int, mode: str = "fast",
                 cameras: tuple[str, ...] = ("third", "wrist")):
        from mujoco import gl_context

        check(mode in RENDER_MODES, "render_mode", f"one of {RENDER_MODES}", mode)
        n = len(cameras)
        check(isinstance(size, int) and 8 <= size and n * size <= model.vis.global_.offwidth
              and size <= model.vis.global_.offheight, "size",
              f"an int with {n} * size <= offwidth={model.vis.global_.offwidth}", size)
        self.model, self.size, self.mode, self.cameras = model, size, mode, tuple(cameras)
        self._cams = []
        for name in cameras:
            cid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name)
            check(cid >= 0, "camera", "a camera of the model", name)
            cam = mujoco.MjvCamera()
            cam.type, cam.fixedcamid = mujoco.mjtCamera.mjCAMERA_FIXED, cid
            self._cams.append(cam)
        self._gl = gl_context.GLContext(n * size, size)
        self._gl.make_current()
        self._con = _with_quality(
            model, mode, lambda: mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150))
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._con)
        self._scene = mujoco.MjvScene(model, maxgeom=1000)
        _set_flags(self._scene, mode)
        self._opt, self._pert = _default_option(), mujoco.MjvPerturb()
        self._rects = [mujoco.MjrRect(i * size, 0, size, size) for i in range(n)]
        self._full = mujoco.MjrRect(0, 0, n * size, size)
        self._buf = np.empty((size, n * size, 3), np.uint8)

    def render(self, data: mujoco.MjData, copy: bool = True) -> dict[str, np.ndarray]:
        self._gl.make_current()
        m = self.model
        for cam, rect in zip(self._cams, self._rects):
            mujoco.mjv_updateScene(m, data, self._opt, self._pert, cam,
                                   mujoco.mjtCatBit.mjCAT_ALL, self._scene)
            mujoco.mjr_render(rect, self._scene, self._con)
        mujoco.mjr_readPixels(self._buf, None, self._full, self._con)
        img = self._buf[::-1]
        S = self.size
        return {name: (img[:, i * S:(i + 1) * S].copy() if copy else img[:, i * S:(i + 1) * S])
                for i, name in enumerate(self.cameras)}

    def close(self) -> None:
        if getattr(self, "_gl", None) is not None:
            self._gl.make_current()
            self._con.free()
            self._gl.free()
            self._gl = None


def _default_option() -> mujoco.MjvOption:
    opt = mujoco.MjvOption()
    for g in range(6):
        opt.geomgroup[g] = 1 if g < 3 else 0
        opt.sitegroup[g] = 0
    return opt


class CameraRenderer(_GLOwner):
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
        self._option = _default_option()

    def _renderer(self, cam: str) -> mujoco.Renderer:
        r = self._renderers.get(cam)
        if r is None:
            r = _with_quality(self.model, self.mode,
                              lambda: mujoco.Renderer(self.model, self.height, self.width))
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
