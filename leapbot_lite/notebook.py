"""Notebook set-up: ``from leapbot_lite.notebook import setup; scale = setup()``.

Seeds everything, keeps headless defaults (never overriding the user's ``MUJOCO_GL`` or
``MPLBACKEND``), and prints the active scale so the reader knows which numbers they see.
"""

from __future__ import annotations

import os

from leapbot_lite.config import artifacts_root, get_scale, seed_everything


def setup(seed: int = 0, scale: str | None = None) -> str:
    """Seed, pick the scale (``$LEAPBOT_SCALE``, default ``toy``) and return it."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    scale = get_scale(scale)
    seed_everything(seed)
    print(f"leapbot-lite: scale={scale!r} (set LEAPBOT_SCALE=toy|small|paper), seed={seed}, "
          f"artifacts in {artifacts_root()}")
    return scale
