"""Interactive 3D viewing of episodes with viser, live and recorded.

Public API (see docs/CONTRACTS.md)::

    from leapbot_lite.viewer import EpisodeViewer, record_episode, show_recording
    EpisodeViewer(path, host="127.0.0.1", port=0).serve()     # live: dataset dir or episode file
    html = record_episode(episode_path_or_dict, "ep.html", predicted_tcp=None)  # + ep.viser
    show_recording(html)                                       # inline in a notebook

``predicted_tcp``: a list over decision steps of ``(step, (H, 3) positions, R executed)``.
Imports are lazy: ``import leapbot_lite.viewer`` loads neither viser nor MuJoCo.
"""

from __future__ import annotations

import importlib

_LAZY = {
    "EpisodeViewer": "leapbot_lite.viewer.player",
    "EpisodePlayer": "leapbot_lite.viewer.player",
    "MujocoScene": "leapbot_lite.viewer.scene",
    "record_episode": "leapbot_lite.viewer.record",
    "show_recording": "leapbot_lite.viewer.record",
}

__all__ = list(_LAZY)


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'leapbot_lite.viewer' has no attribute {name!r}")
