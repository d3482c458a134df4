"""``leapbot view PATH [--port P] [--host H] [--record OUT.html] [--episode I] [--json]``.

PATH is a dataset directory or one episode file. Without ``--record`` it serves the viewer
until Ctrl-C and prints its URL; with ``--record OUT.html`` it writes ``OUT.html`` and
``OUT.viser`` and exits. A host other than loopback is warned about (the page has no login).
"""

from __future__ import annotations

import argparse
import ipaddress
import json
import sys

from leapbot_lite.config import check


def add_server_arguments(parser: argparse.ArgumentParser) -> None:
    """``--port`` and ``--host`` of ``leapbot view`` and ``leapbot play``."""
    parser.add_argument("--port", type=int, default=0, help="port (0 = pick a free one)")
    parser.add_argument("--host", default="127.0.0.1",
                        help="interface to bind (default 127.0.0.1; others warn)")


def check_port(port: int) -> None:
    check(0 <= port <= 65535, "--port", "an int in [0, 65535] (0 = free port)", port)


def warn_exposed(verb: str, host: str) -> None:
    """One warning line when ``host`` is not a loopback address (the page has no login)."""
    if not is_loopback(host):
        print(f"leapbot {verb}: warning: binding {host!r} makes the page reachable from other "
              f"machines, and it has no authentication; the default is 127.0.0.1",
              file=sys.stderr)


def warn_port_moved(verb: str, asked: int, got: int) -> None:
    if asked and got != asked:
        print(f"leapbot {verb}: warning: port {asked} was busy, using {got}", file=sys.stderr)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("path", help="dataset directory or one episode file (.npz)")
    add_server_arguments(parser)
    parser.add_argument("--episode", type=int, default=0, help="episode shown first / recorded")
    parser.add_argument("--record", metavar="OUT.html", default=None,
                        help="record the episode to OUT.html + OUT.viser and exit")
    parser.add_argument("--no-images", action="store_true",
                        help="with --record: leave the camera images out (smaller file)")
    parser.add_argument("--json", action="store_true", help="end with one JSON line")


def is_loopback(host: str) -> bool:
    """``localhost`` or a loopback address (127.0.0.0/8, ::1)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def run(args: argparse.Namespace) -> int:
    check_port(args.port)
    check(args.episode >= 0, "--episode", "a non-negative index", args.episode)
    if args.record is not None:
        from leapbot_lite.viewer.record import record_episode

        html = record_episode(args.path, args.record, episode=args.episode,
                              images=not args.no_images)
        viser_file = html.with_suffix(".viser")
        out = {"html": str(html), "viser": str(viser_file), "html_bytes": html.stat().st_size,
               "viser_bytes": viser_file.stat().st_size}
        print(json.dumps(out) if args.json else
              f"recorded {viser_file} ({out['viser_bytes']} bytes) and {html}")
        return 0
    from leapbot_lite.viewer.player import EpisodeViewer, check_bindable

    check_bindable(args.host, args.port, field="--host")   # before any episode is loaded
    warn_exposed("view", args.host)

    viewer = EpisodeViewer(args.path, host=args.host, port=args.port, episode=args.episode)
    warn_port_moved("view", args.port, viewer.port)
    n = len(viewer.source)
    if args.json:
        print(json.dumps({"url": viewer.url, "port": viewer.port, "episodes": n}), flush=True)
    else:
        print(f"leapbot view: {n} episode(s) at {viewer.url}  (Ctrl-C to stop)", flush=True)
    viewer.serve()
    return 0
