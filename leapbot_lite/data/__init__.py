"""Demonstration datasets of the UR5 world.

* :mod:`~leapbot_lite.data.episodes` - the on-disk format (one ``.npz`` per episode + a
  manifest), :func:`read_episode`, :class:`EpisodeDir`, :class:`EpisodeError`;
* :mod:`~leapbot_lite.data.demos` - :func:`generate_demos` (scripted expert, resumable);
* :mod:`~leapbot_lite.data.windows` - :class:`WindowDataset` (observation, action chunk with a
  pad mask, future frames) and :func:`split_episodes`;
* :mod:`~leapbot_lite.data.stages` - pipeline stage ``demos``; ``cli_demos`` - ``leapbot demos``;
* :mod:`~leapbot_lite.data.plots` - figures of the notebook ``00_the_ur5_world``.

Importing this package imports neither MuJoCo (only generating demonstrations does) nor
torch (only :class:`WindowDataset` does).
"""

from leapbot_lite.data.episodes import EpisodeDir, EpisodeError, read_episode

_LAZY = {
    "generate_demos": "leapbot_lite.data.demos",
    "WindowDataset": "leapbot_lite.data.windows",
    "split_episodes": "leapbot_lite.data.windows",
}


def __getattr__(name):  # torch is imported only when WindowDataset is used (fast worker start)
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
