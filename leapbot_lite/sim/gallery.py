"""Pictures of the world for notebooks and figures: a perturbation grid and an episode filmstrip.

Library side of notebook 00 (the notebook stays thin): every function returns arrays/strings,
plotting is left to the caller.
"""

from __future__ import annotations

import numpy as np

from leapbot_lite.sim.perturbations import PERTURBATION_AXES


def perturbation_gallery(env, seed: int = 0, severity: float = 1.0,
                         axes: tuple[str, ...] = PERTURBATION_AXES) -> list[dict]:
    """The same episode seed under each axis at ``severity``, preceded by the nominal scene.

    Returns ``[{"axis": None | axis, "third": (S, S, 3), "wrist": (S, S, 3), "instruction"}]``;
    the env's perturbation is restored afterwards.
    """
    saved = dict(env.perturb)
    out = []
    try:
        for axis in (None, *axes):
            env.set_perturbation({axis: severity} if axis else None)
            obs = env.reset(seed)
            out.append({"axis": axis, "third": obs["third"], "wrist": obs["wrist"],
                        "instruction": obs["instruction"]})
    finally:
        env.set_perturbation(saved)
    return out


def filmstrip(frames: np.ndarray, n: int = 8) -> np.ndarray:
    """``n`` evenly spaced frames of ``(T, H, W, 3)`` side by side -> ``(H, n * W, 3)``."""
    frames = np.asarray(frames)
    idx = np.linspace(0, len(frames) - 1, min(n, len(frames))).round().astype(int)
    return np.concatenate(list(frames[idx]), axis=1)
