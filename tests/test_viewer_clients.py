"""Six websocket clients connected at once all keep receiving the viewer's frame updates."""

import threading
import time

import msgspec
import numpy as np
import viser
import zstandard
from websockets.sync.client import connect

from leapbot_lite.viewer.player import EpisodeViewer
from tests.viewer_fixtures import synthetic_episode, toy_arm_model, toy_arm_signature

N_CLIENTS = 6
NODE = "/world/link3"


def decode_window(raw: bytes) -> list[dict]:
    """Messages of one viser websocket window (16-byte header, zstd msgpack, raw buffers)."""
    size, clen = int.from_bytes(raw[:8], "little"), int.from_bytes(raw[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(raw[16:16 + clen], max_output_size=size)
    return list(msgspec.msgpack.decode(inner)["messages"])


class Client(threading.Thread):
    """Reads windows until ``stop`` or ``deadline``; remembers the poses received for NODE."""

    def __init__(self, url: str, deadline: float):
        super().__init__(daemon=True)
        self.url, self.deadline = url, deadline
        self.windows, self.poses, self.error = 0, [], None
        self.stop = threading.Event()

    def run(self) -> None:
        try:
            with connect(self.url, subprotocols=[f"viser-v{viser.__version__}"],
                         open_timeout=10, max_size=None) as ws:
                while not self.stop.is_set() and time.time() < self.deadline:  # bounded
                    try:
                        raw = ws.recv(timeout=0.2)
                    except TimeoutError:
                        continue
                    self.windows += 1
                    for m in decode_window(raw):
                        if m.get("name") == NODE and m["type"] == "SetOrientationMessage":
                            self.poses.append(tuple(m["wxyz"]))
        except Exception as e:  # surfaced by the test
            self.error = e


def test_six_clients_all_keep_receiving_updates():
    model = toy_arm_model()
    T = 40
    ep = synthetic_episode(model, steps=T)
    viewer = EpisodeViewer(ep, model=model, signature=toy_arm_signature())
    deadline = time.time() + 60
    clients = [Client(f"ws://127.0.0.1:{viewer.port}", deadline) for _ in range(N_CLIENTS)]
    try:
        for c in clients:
            c.start()
        while time.time() < deadline and not all(c.windows > 0 for c in clients):
            time.sleep(0.05)                      # every client got the scene backlog
        assert all(c.windows > 0 for c in clients), [c.error for c in clients]
        sent = []
        for t in range(1, T):
            viewer.set_step(t)
            sent.append(tuple(viewer.player.scene.body_nodes[model.body("link3").id].wxyz))
            time.sleep(0.03)
        final = np.array(sent[-1])
        while time.time() < deadline and not all(
                c.poses and np.allclose(c.poses[-1], final) for c in clients):
            time.sleep(0.05)
    finally:
        for c in clients:
            c.stop.set()
        for c in clients:
            c.join(timeout=10)
        viewer.stop()
    for i, c in enumerate(clients):
        assert c.error is None, (i, c.error)
        assert not c.is_alive(), i
        np.testing.assert_allclose(c.poses[-1], final, atol=1e-9)   # reached the last frame
        # kept receiving along the way (windows may merge a few frames, never most of them)
        distinct = {np.round(p, 9).tobytes() for p in map(np.array, c.poses)}
        assert len(distinct) >= (T - 1) // 3, (i, len(distinct))
