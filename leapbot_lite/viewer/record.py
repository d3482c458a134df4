"""Offline playback: an episode recorded to a ``.viser`` file and a standalone HTML page.

``record_episode(episode, "ep.html")`` builds the episode's scene in a private viser server
(127.0.0.1, a free port, no client needed), records every frame with viser's scene serializer
(``server.get_scene_serializer()``: the scene state, then each frame's messages separated by
``insert_sleep(1 / control_hz)``), and writes

* ``ep.viser``: the recording (zstd-compressed msgpack); it plays in any viser client at
  ``index.html?playbackPath=<url of ep.viser>``;
* ``ep.html``: one self-contained page (viser's client + the recording, base64) that opens from
  ``file://`` with no server: play/pause (space bar), a time slider, speed, looping.

GUI elements are not part of a recording (viser excludes them), so the instruction and the
outcome are in the scene as a label (``/info``). ``show_recording("ep.html")`` returns an
IPython object that shows the page inline in a notebook::

    from leapbot_lite.viewer import record_episode, show_recording
    html = record_episode(ep, "artifacts/rollout.html", predicted_tcp=policy_plans)
    show_recording(html)          # last expression of a notebook cell
"""

from __future__ import annotations

import html as html_module
import logging
from pathlib import Path

from leapbot_lite.config import check
from leapbot_lite.io import atomic_write_bytes
from leapbot_lite.viewer.episodes import (EpisodeSource, episode_image_size, perturbed_cameras,
                                          world_model)
from leapbot_lite.viewer.player import EpisodePlayer, start_server, stop_server

log = logging.getLogger(__name__)


def record_episode(episode_path_or_dict, out_html, predicted_tcp=None, *, episode: int = 0,
                   model=None, signature: str | None = None, images: bool = True,
                   dark_mode: bool = False) -> Path:
    """Record an episode to ``out_html`` (standalone page) and ``out_html`` with ``.viser``.

    ``episode_path_or_dict``: an episode file, a dataset directory (then ``episode`` picks
    which), or an episode dict. ``predicted_tcp``: the contract's list of ``(step, (H, 3), R)``
    (tool paths drawn per decision step). ``model``/``signature``: the world (default: the one
    ``leapbot_lite.sim`` builds; the episode's ``model_signature`` must match). ``images``:
    show the camera images on the frustums (most of the file size). Returns the HTML path.
    """
    out_html = Path(out_html)
    check(out_html.suffix.lower() in (".html", ".htm"), "out_html", "a path ending in .html",
          str(out_html))
    for path in (out_html, out_html.with_suffix(".viser")):   # before the recording starts
        check(not path.is_dir(), "out_html", "a file path", f"{path}: an existing directory")
    parent = next((p for p in out_html.parents if p.exists()), None)
    check(parent is None or parent.is_dir(), "out_html", "a path below a directory",
          f"{out_html}: {parent} is a file")
    data = record_bytes(episode_path_or_dict, predicted_tcp, episode=episode, model=model,
                        signature=signature, images=images, dark_mode=dark_mode)
    atomic_write_bytes(out_html.with_suffix(".viser"), data["viser"])
    atomic_write_bytes(out_html, data["html"].encode("utf-8"))
    log.info("recorded %d steps: %s (%d bytes), %s", data["steps"], out_html.with_suffix(".viser"),
             len(data["viser"]), out_html)
    return out_html


def record_bytes(episode_path_or_dict, predicted_tcp=None, *, episode: int = 0, model=None,
                 signature: str | None = None, images: bool = True,
                 dark_mode: bool = False) -> dict:
    """The recording in memory: ``{"viser": bytes, "html": str, "steps": T}``."""
    source = EpisodeSource(episode_path_or_dict)
    ep = source.load(episode)
    cams = None
    if model is None:
        model, signature = world_model(image_size=episode_image_size(ep))
        cams = perturbed_cameras(ep.get("meta") or {}, episode_image_size(ep))
    if not images:
        ep = {k: v for k, v in ep.items() if k not in ("third", "wrist")}
    server = start_server("127.0.0.1", 0, label="leapbot recording")
    try:
        player = EpisodePlayer(server, model)
        player.load(ep, predicted_tcp, signature, source.file(episode), cams)
        hz = float((ep.get("meta") or {}).get("control_hz") or 10)
        # Two serializers see the same messages: one becomes the .viser file, the other the
        # HTML page (a serializer can be consumed once).
        recorders = [server.get_scene_serializer(), server.get_scene_serializer()]
        for t in range(1, player.T):
            for r in recorders:
                r.insert_sleep(1.0 / hz)
            player.apply_frame(t)
        for r in recorders:
            r.insert_sleep(1.0 / hz)  # hold the last frame for one step
        viser_bytes = recorders[0].serialize()
        page = recorders[1].as_html(dark_mode=dark_mode)
    finally:
        stop_server(server)
    return {"viser": viser_bytes, "html": page, "steps": player.T}


def client_html_bytes() -> int:
    """Size of viser's prebuilt client page (what a standalone page adds to a recording)."""
    import viser

    return (Path(viser.__file__).parent / "client" / "build" / "index.html").stat().st_size


def show_recording(path, height: int = 520):
    """An IPython ``HTML`` object showing a recorded page inline (works offline and in saved
    notebooks: the page is embedded as the iframe's ``srcdoc``). ``path``: the ``.html`` file
    written by :func:`record_episode`."""
    from IPython.display import HTML

    path = Path(path)
    check(path.is_file(), "path", "a recorded .html file (record_episode output)", str(path))
    page = path.read_text(encoding="utf-8")
    escaped = html_module.escape(page, quote=True)
    # (wrapped in a div: IPython warns about a bare <iframe> in HTML)
    return HTML(f'<div><iframe srcdoc="{escaped}" width="100%" height="{int(height)}" '
                f'style="border:1px solid #ddd" title="{html_module.escape(path.name)}">'
                f'</iframe></div>')
