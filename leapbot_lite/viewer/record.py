"""Offline playback: an episode recorded to a ``.viser`` file and a standalone HTML page.

``record_episode(episode, "ep.html")`` builds the episode's scene in a private viser server and
records every frame with viser's scene serializer (frames ``1 / control_hz`` apart), writing
``ep.viser`` (the recording; any viser client plays it at ``?playbackPath=<its url>``) and
``ep.html`` (viser's client + the recording in one page that opens from ``file://``).
GUI elements are not recorded, so the instruction and outcome are a scene label (``/info``).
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
    """Record an episode to ``out_html`` (standalone page) and ``out_html`` with ``.viser``;
    returns the HTML path.

    ``episode_path_or_dict``: an episode file, a dataset directory (``episode`` picks which),
    or an episode dict. ``predicted_tcp``: the contract's list of ``(step, (H, 3), R)``.
    ``model``/``signature``: the world (default: the one ``leapbot_lite.sim`` builds).
    ``images``: show the camera images on the frustums.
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
        # one serializer for the .viser file, one for the page (each is consumed once)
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
    """An IPython ``HTML`` object showing the page :func:`record_episode` wrote at ``path``
    inline (embedded as the iframe's ``srcdoc``)."""
    from IPython.display import HTML

    path = Path(path)
    check(path.is_file(), "path", "a recorded .html file (record_episode output)", str(path))
    page = path.read_text(encoding="utf-8")
    escaped = html_module.escape(page, quote=True)
    # (wrapped in a div: IPython warns about a bare <iframe> in HTML)
    return HTML(f'<div><iframe srcdoc="{escaped}" width="100%" height="{int(height)}" '
                f'style="border:1px solid #ddd" title="{html_module.escape(path.name)}">'
                f'</iframe></div>')
