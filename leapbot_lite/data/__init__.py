"""Demonstration datasets of the UR5 world: the episode format (``episodes``), expert
demonstrations (``demos``, stage ``demos``, ``leapbot demos``), training windows (``windows``)
and the figures of notebook 00 (``plots``).

Importing this package imports neither MuJoCo nor torch (only :class:`WindowDataset` does).
"""

from leapbot_lite.data.episodes import EpisodeDir, EpisodeError, read_episode

_LAZY = {
    "generate_demos": "leapbot_lite.data.demos",
    "WindowDataset": "leapbot_lite.data.windows",
    "split_episodes": "leapbot_lite.data.windows",
}


def __getattr__(name):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'leapbot_lite.data' has no attribute {name!r}")


__all__ = [
    "EpisodeDir",
    "EpisodeError",
    "WindowDataset",
    "generate_demos",
    "read_episode",
    "split_episodes",
]
