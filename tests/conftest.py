"""Shared test settings: toy scale, headless backends, a private artifacts root per session."""

import os

os.environ.setdefault("LEAPBOT_SCALE", "toy")
os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("MUJOCO_GL", "egl")
