"""The viewer reaches viser through its public API (poses, batching, server shutdown)."""

import ast
import pathlib
import threading

import leapbot_lite.viewer as viewer_pkg
from leapbot_lite.viewer.player import start_server, stop_server

# viser internals the viewer once used; ``player.set_image``'s image fields are the one kept
# private path (pre-encoded JPEG bytes, its own test in test_viewer_player.py)
PRIVATE = {"_impl", "_queue_scene_message", "_websock_server", "_server_thread", "_messages"}


def _private_uses(path: pathlib.Path):
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Attribute) and node.attr in PRIVATE:
            yield f"{path.name}:{node.lineno} .{node.attr}"
        elif isinstance(node, ast.Constant) and node.value in PRIVATE:   # getattr(x, "_...")
            yield f"{path.name}:{node.lineno} {node.value!r}"
        elif isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] == "viser":
            for alias in node.names:
                parts = f"{node.module}.{alias.name}".split(".")[1:]
                if any(p.startswith("_") for p in parts):
                    yield f"{path.name}:{node.lineno} from {node.module} import {alias.name}"
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.startswith("viser._"):
                    yield f"{path.name}:{node.lineno} import {alias.name}"


def test_viewer_uses_no_viser_internals():
    files = sorted(pathlib.Path(viewer_pkg.__file__).parent.glob("*.py"))
    assert len(files) > 5
    assert [u for f in files for u in _private_uses(f)] == []


def test_stop_server_ends_the_server_thread_and_keeps_stdout_clean(capsys):
    before = set(threading.enumerate())
    server = start_server("127.0.0.1", 0)
    started = [t for t in threading.enumerate() if t not in before and t.daemon]
    assert started, "viser serves from a daemon thread"
    server.scene.add_frame("/a", show_axes=False)
    stop_server(server)
    assert [t for t in started if t.is_alive()] == []
    out, err = capsys.readouterr()
    assert "Server stopped" not in out and "Server stopped" in err
