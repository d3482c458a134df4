"""Where the viewer's episodes and world model come from, and the checks on them."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from leapbot_lite.config import ConfigError, check, get_scale


class EpisodeSource:
    """Episodes to view from a dataset directory (``manifest.json`` + ``episode_*.npz``), one
    episode file or an episode dict: ``len(src)``, ``src.labels`` (the picker), ``src.load(i)``.
    """

    def __init__(self, source):
        self.dir, self._episode = None, None
        self.where = "<episode dict>"
        if isinstance(source, dict):
            self._episode = source
            self.labels = [_label(0, source.get("meta", {}))]
            return
        path = Path(source)
        self.where = str(path)
        from leapbot_lite.data import EpisodeDir

        if path.is_dir():
            self.dir = EpisodeDir(path)
            check(len(self.dir) > 0, f"{path}", "a directory with at least one episode", 0)
            self.labels = [_label(i, e) for i, e in enumerate(self.dir.entries)]
        elif path.is_file():
            self.labels = [f"0: {path.name}"]
        else:
            raise ConfigError(f"{path}: expected an episode file (.npz) or a dataset directory, "
                              f"but it does not exist")

    def __len__(self) -> int:
        return len(self.dir) if self.dir is not None else 1

    def load(self, i: int = 0) -> dict:
        """Episode ``i`` (arrays + ``meta``); clear :class:`ConfigError` naming the file."""
        check(isinstance(i, (int, np.integer)) and 0 <= i < len(self), "episode",
              f"an index in [0, {len(self)})", i)
        if self.dir is not None:
            return self.dir.episode(int(i))
        if self._episode is None:
            from leapbot_lite.data import read_episode

            return read_episode(Path(self.where))
        return self._episode

    def file(self, i: int) -> str:
        return str(self.dir.file(i)) if self.dir is not None else self.where


def episode_image_size(ep: dict) -> int | None:
    """Frame size ``S`` of an episode's ``(T, S, S, 3)`` camera images, if it has any."""
    img = ep.get("third")
    return int(np.asarray(img).shape[1]) if img is not None and np.ndim(img) == 4 else None


def _label(i: int, meta: dict) -> str:
    outcome = "success" if meta.get("success") else (meta.get("failure_reason") or "failure")
    instr = str(meta.get("instruction", ""))[:40]
    return f"{i}: {outcome} - {instr}" if instr else f"{i}: {outcome}"


def _world_config(scale: str | None, image_size: int | None):
    """The scale's ``WorldConfig`` at ``image_size`` (the episode's frame size, part of the
    world's MJCF and so of its signature; default: the preset's)."""
    from leapbot_lite.sim import WorldConfig

    cfg = WorldConfig.preset(get_scale(scale))
    if image_size is not None and image_size != cfg.image_size:
        cfg = dataclasses.replace(cfg, image_size=int(image_size))
    return cfg


def world_model(scale: str | None = None, image_size: int | None = None):
    """``(mujoco.MjModel, signature)`` of the world built by ``leapbot_lite.sim.make_env``."""
    from leapbot_lite.sim import make_env

    env = make_env(_world_config(scale, image_size))
    return env.model, str(env.model_signature())


CAMERA_FIELDS = ("cam_pos", "cam_quat", "cam_fovy")


def perturbed_cameras(meta: dict, image_size: int | None = None) -> dict | None:
    """The camera fields (``cam_pos``, ``cam_quat``, ``cam_fovy``) an episode was recorded with.

    The camera perturbation moves the camera per episode (from the seed) without changing the
    model signature, so the world is rebuilt with the episode's ``perturbation`` and reset to
    its seed. ``None`` when there is no camera perturbation.
    """
    pert = dict(meta.get("perturbation") or {})
    if not pert.get("camera") or meta.get("seed") is None:
        return None
    from leapbot_lite.sim import make_env

    env = make_env(_world_config(None, image_size), perturb=pert)
    env.reset(int(meta["seed"]), images=False)
    out = {f: np.array(getattr(env.model, f), copy=True) for f in CAMERA_FIELDS}
    env.close()
    return out


def check_episode(ep: dict, model, signature: str | None, where: str) -> int:
    """Check ``ep`` can be played on ``model``; returns its number of steps ``T``."""
    if not isinstance(ep, dict) or "qpos" not in ep:
        got = sorted(ep)[:8] if isinstance(ep, dict) else type(ep).__name__
        raise ConfigError(f"{where}: expected an episode with a 'qpos' array, got keys {got}")
    meta = ep.get("meta") or {}
    check(isinstance(meta, dict), f"{where}: meta", "a dict", type(meta).__name__)
    got = meta.get("model_signature")
    if signature is not None and got != signature:
        raise ConfigError(
            f"{where}: model_signature: expected {signature!r} (the world this viewer "
            f"builds), got {got!r}: the episode was recorded with another model")
    qpos = np.asarray(ep["qpos"])
    check(qpos.ndim == 2 and qpos.shape[1] == model.nq and len(qpos) >= 1,
          f"{where}: qpos", f"shape (T>=1, nq={model.nq}) for this world model", qpos.shape)
    T = len(qpos)
    if "tcp" in ep:
        tcp = np.asarray(ep["tcp"])
        check(tcp.shape == (T, 3), f"{where}: tcp", f"shape ({T}, 3)", tcp.shape)
    for view in ("third", "wrist"):
        if view in ep and ep[view] is not None:
            img = np.asarray(ep[view])
            check(img.ndim == 4 and img.shape[0] == T and img.shape[3] == 3,
                  f"{where}: {view}", f"uint8 images of shape ({T}, H, W, 3)", img.shape)
    return T


def normalize_plan(predicted_tcp, T: int, agent_info=None) -> list[tuple[int, np.ndarray, int]]:
    """Predicted tool paths as a sorted list of ``(step, positions (H, 3) float, R executed)``.

    ``predicted_tcp``: the contract's list of ``(step, (H, 3), R)``; ``None`` reads decision
    steps from ``agent_info`` (entries with a ``"predicted_tcp"`` and optionally ``"executed"``
    key), else no plan.
    """
    if predicted_tcp is None and agent_info:
        predicted_tcp = [(t, e["predicted_tcp"], e.get("executed", len(e["predicted_tcp"])))
                         for t, e in enumerate(agent_info)
                         if isinstance(e, dict) and e.get("predicted_tcp") is not None]
    if not predicted_tcp:
        return []
    out = []
    for k, item in enumerate(predicted_tcp):
        check(isinstance(item, (tuple, list)) and len(item) == 3, f"predicted_tcp[{k}]",
              "a (step, positions (H, 3), R executed) triple", type(item).__name__)
        step, pos, R = item
        pos = np.asarray(pos, dtype=np.float64)
        check(isinstance(step, (int, np.integer)) and 0 <= step < T, f"predicted_tcp[{k}].step",
              f"an int in [0, {T})", step)
        check(pos.ndim == 2 and pos.shape[1] == 3 and len(pos) >= 1,
              f"predicted_tcp[{k}].positions", "shape (H>=1, 3)", pos.shape)
        check(isinstance(R, (int, np.integer)) and 0 <= R <= len(pos),
              f"predicted_tcp[{k}].R", f"an int in [0, H={len(pos)}]", R)
        check(np.isfinite(pos).all(), f"predicted_tcp[{k}].positions", "finite values", "NaN/inf")
        out.append((int(step), pos, int(R)))
    out.sort(key=lambda x: x[0])
    steps = [s for s, _, _ in out]
    check(len(set(steps)) == len(steps), "predicted_tcp", "one entry per decision step",
          f"repeated steps {sorted(s for s in set(steps) if steps.count(s) > 1)}")
    return out


def active_plan(plan_steps: list[int], t: int) -> int:
    """Index of the decision in force at step ``t`` (the last one at or before ``t``), or -1."""
    return int(np.searchsorted(np.asarray(plan_steps), t, side="right")) - 1
