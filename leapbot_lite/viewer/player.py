"""Play an episode in viser: the robot, the two camera frustums, the predicted tool path.

:class:`EpisodePlayer` (no GUI; the recorder uses it) draws one episode into a server's scene;
:class:`EpisodeViewer` adds a server and the GUI (timeline, play/pause, episode picker).

Scene tree: ``/world/<body>/<geom>`` (robot and props), ``/cameras/{third,wrist}``,
``/overlay/tcp``, ``/overlay/tcp_path``, ``/overlay/plan/d<step>/{executed,planned}``, ``/info``.
"""

from __future__ import annotations

import contextlib
import errno
import importlib.util
import io
import socket
import sys
import threading
import time
import weakref

import numpy as np

from leapbot_lite.config import ConfigError
from leapbot_lite.viewer.episodes import (CAMERA_FIELDS, EpisodeSource, active_plan,
                                          check_episode, episode_image_size, normalize_plan,
                                          perturbed_cameras, world_model)
from leapbot_lite.viewer.scene import MujocoScene

VIEWS = ("third", "wrist")
EXECUTED_RGB, PLANNED_RGB, TCP_RGB = (40, 180, 60), (245, 140, 20), (120, 120, 130)
SPEEDS = ("0.25x", "0.5x", "1x", "2x", "4x")


def _remember_missing_image_codecs() -> None:
    """viser tries ``import cv2`` (and imageio ``import pillow_heif``) for every image; record
    each missing one once (``sys.modules[name] = None`` makes later imports fail at once)."""
    for name in ("cv2", "pillow_heif"):
        if name not in sys.modules and importlib.util.find_spec(name) is None:
            sys.modules[name] = None


_remember_missing_image_codecs()


def encode_jpeg(image: np.ndarray, quality: int = 80) -> bytes:
    """JPEG bytes of an RGB ``(H, W, 3)`` uint8 image (Pillow)."""
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(image, dtype=np.uint8)).save(buf, format="JPEG",
                                                                      quality=quality)
    return buf.getvalue()


def set_image(handle, image: np.ndarray, jpeg: bytes | None = None) -> None:
    """Show ``image`` on a frustum or GUI image handle, from pre-encoded ``jpeg`` when given:
    the bytes go to the field viser's own setter assigns (``_image_data`` on frustums, ``_data``
    on GUI images), else the setter encodes ``image``."""
    hints = getattr(handle, "_prop_hints", {})
    field = "_image_data" if "_image_data" in hints else "_data" if "_data" in hints else None
    if jpeg is None or field is None or "_format" not in hints:
        handle.image = image
        return
    handle._image = image
    if handle._format != "jpeg":
        handle._format = "jpeg"
    setattr(handle, field, jpeg)


def check_bindable(host: str, port: int = 0, field: str = "host", timeout: float = 3.0) -> None:
    """Refuse (``ConfigError`` naming ``field``) a ``host`` this machine cannot listen on
    (viser retries any failed bind on the next port, forever): resolved within ``timeout`` s,
    then bound at ``port``, or at port 0 when ``port`` is busy (viser moves off it)."""
    found: dict = {}

    def resolve() -> None:
        try:
            found["addr"] = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM,
                                               flags=socket.AI_PASSIVE)[0]
        except (OSError, UnicodeError) as e:
            found["error"] = getattr(e, "strerror", None) or str(e)

    def refuse(why: str):
        raise ConfigError(f"{field}: expected an address or name of this machine to listen on, "
                          f"got {host!r} ({why})")

    thread = threading.Thread(target=resolve, daemon=True)
    thread.start()
    thread.join(timeout)
    if "addr" not in found:
        refuse(found.get("error", f"no answer from the resolver in {timeout:g} s"))
    family, kind, proto, _, addr = found["addr"]
    for p in (port, 0) if port else (0,):
        with socket.socket(family, kind, proto) as sock:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                sock.bind((addr[0], p, *addr[2:]))
                return
            except OSError as e:
                if not (p and e.errno == errno.EADDRINUSE):
                    refuse(e.strerror or str(e))


_SERVER_THREADS = weakref.WeakKeyDictionary()   # server -> the threads it started
_START_LOCK = threading.Lock()


def start_server(host: str = "127.0.0.1", port: int = 0, label: str = "leapbot viewer"):
    """A ``viser.ViserServer`` whose console banner goes to stderr (stdout stays for --json);
    a ``host`` that cannot be bound is refused first (:func:`check_bindable`). The daemon
    threads it starts are remembered for :func:`stop_server`."""
    import viser

    check_bindable(host, port)

    with _START_LOCK, contextlib.redirect_stdout(sys.stderr):
        before = set(threading.enumerate())
        server = viser.ViserServer(host=host, port=port, label=label, verbose=False)
        _SERVER_THREADS[server] = [t for t in threading.enumerate()
                                   if t not in before and t.daemon]
    server.scene.set_up_direction("+z")
    return server


def stop_server(server, timeout: float = 10.0) -> None:
    """``server.stop()`` with its "Server stopped" line (printed by viser's event-loop thread)
    on stderr: the server's threads are joined (``timeout`` s in all) before stdout is restored."""
    deadline = time.monotonic() + timeout
    with contextlib.redirect_stdout(sys.stderr):
        server.stop()
        for thread in _SERVER_THREADS.pop(server, ()):
            thread.join(timeout=max(0.0, deadline - time.monotonic()))


class EpisodePlayer:
    """One episode in ``server``'s scene; ``apply_frame(t)`` shows step ``t``: body poses, the
    frustums at the ``third`` and ``wrist`` cameras with their images, the TCP marker and the
    tool path of the chunk in force (executed part green, the rest orange: receding horizon)."""

    def __init__(self, server, model, jpeg_quality: int = 80, frustum_scale: float = 0.08):
        self.server, self.model = server, model
        self.scene = MujocoScene(server, model)
        self.jpeg_quality, self.frustum_scale = jpeg_quality, frustum_scale
        self.cameras = {v: self.scene.camera_id(v) for v in VIEWS}
        self.ep: dict | None = None
        self.T, self.step = 0, -1
        self.plan: list = []
        self._nodes: list = []  # per-episode nodes (removed on the next load)
        self._frustums: dict = {}
        self._plan_nodes: list = []
        self._active = -1
        self.show_plan = True
        self._set_initial_camera()

    def _set_initial_camera(self) -> None:
        """Start where the model's ``overview`` camera looks from, else from ``model.stat``."""
        stat = self.model.stat
        center, extent = np.asarray(stat.center, np.float64), float(stat.extent)
        cam = self.server.initial_camera
        ov = self.scene.camera_id("overview")
        if ov >= 0:
            self.scene.set_qpos(self.model.qpos0)
            pos, _ = self.scene.camera_pose(ov)
            forward = self.scene.data.cam_xmat[ov].reshape(3, 3)[:, 2] * -1.0
            target = pos + forward * float(np.linalg.norm(center - pos))
            cam.position = tuple(target + 0.7 * (pos - target))  # a little closer in
            cam.look_at = tuple(target)
        else:
            cam.position = tuple(center + extent * np.array([0.9, 1.2, 0.8]))
            cam.look_at = tuple(center)

    # ------------------------------------------------------------------ loading
    def load(self, ep: dict, predicted_tcp=None, signature: str | None = None,
             where: str = "<episode>", cameras: dict | None = None) -> None:
        """Show episode ``ep`` (checked against the model / ``signature``) at step 0.

        ``cameras``: camera fields of the model the episode was recorded with (see
        ``episodes.perturbed_cameras``); default: the model's own."""
        self.T = check_episode(ep, self.model, signature, where)
        m = self.scene.model
        for f in CAMERA_FIELDS:
            getattr(m, f)[:] = (cameras or {}).get(f, getattr(self.model, f))
        self.plan = normalize_plan(predicted_tcp, self.T, ep.get("agent_info"))
        for h in self._nodes:
            h.remove()
        self._nodes, self._frustums, self._plan_nodes = [], {}, []
        self.ep, self.step, self._active = ep, -1, -1
        self.jpegs = {v: [encode_jpeg(f, self.jpeg_quality) for f in np.asarray(ep[v])]
                      for v in VIEWS if ep.get(v) is not None}
        s = self.server.scene
        with self.server.atomic():
            if ep.get("tcp") is not None:
                tcp = np.asarray(ep["tcp"], np.float64)
                if len(tcp) > 1:
                    seg = np.stack([tcp[:-1], tcp[1:]], axis=1)
                    self._nodes.append(s.add_line_segments("/overlay/tcp_path", seg, TCP_RGB,
                                                           thickness=0.003))
                self._tcp = s.add_icosphere("/overlay/tcp", radius=0.012, color=(230, 40, 200),
                                            position=tcp[0])
                self._nodes.append(self._tcp)
            self._plan_nodes = [self._add_plan(*p) for p in self.plan]
            self._nodes += self._plan_nodes
            for view, cam in self.cameras.items():
                img = ep.get(view)
                if cam < 0 or img is None:
                    continue
                h, w = np.asarray(img).shape[1:3]
                self._frustums[view] = s.add_camera_frustum(
                    f"/cameras/{view}", fov=self.scene.camera_fovy(cam), aspect=w / h,
                    scale=self.frustum_scale, image=np.asarray(img[0]), format="jpeg",
                    jpeg_quality=self.jpeg_quality, color=(30, 30, 30), thickness=0.003)
            self._nodes += list(self._frustums.values())
            self._nodes.append(s.add_label("/info", info_text(ep.get("meta") or {}),
                                           position=self._label_position()))
        self.apply_frame(0)

    def _add_plan(self, step: int, pos: np.ndarray, R: int):
        s = self.server.scene
        root = s.add_frame(f"/overlay/plan/d{step:04d}", show_axes=False, visible=False)
        for part, pts, rgb, width in (("executed", pos[:R], EXECUTED_RGB, 0.008),
                                      ("planned", pos[max(R - 1, 0):], PLANNED_RGB, 0.006)):
            if len(pts) >= 2:
                s.add_line_segments(f"/overlay/plan/d{step:04d}/{part}",
                                    np.stack([pts[:-1], pts[1:]], axis=1), rgb, thickness=width)
        colors = np.array([EXECUTED_RGB if i < R else PLANNED_RGB for i in range(len(pos))],
                          np.uint8)
        s.add_point_cloud(f"/overlay/plan/d{step:04d}/points", pos.astype(np.float32), colors,
                          point_size=0.016)
        return root

    def _label_position(self) -> tuple:
        """40 cm above the middle of the bodies that move (the robot and its props)."""
        sc = self.scene
        sc.set_qpos(self.ep["qpos"][0])
        pts = sc.data.xpos[sc.moving] if len(sc.moving) else sc.data.xpos
        return tuple(pts.mean(axis=0) + np.array([0.0, 0.0, 0.4]))

    # ------------------------------------------------------------------ frames
    def apply_frame(self, t: int) -> None:
        """Show step ``t``: poses, frustums and images, TCP marker, the plan in force."""
        assert self.ep is not None, "load() an episode first"
        t = int(np.clip(t, 0, self.T - 1))
        ep = self.ep
        with self.server.atomic():
            self.scene.set_qpos(ep["qpos"][t])
            for view, h in self._frustums.items():
                pos, wxyz = self.scene.camera_pose(self.cameras[view])
                h.position, h.wxyz = pos, wxyz  # viser sends only a changed value
                set_image(h, np.asarray(ep[view][t]), self.jpegs[view][t])
            if ep.get("tcp") is not None:
                self._tcp.position = np.asarray(ep["tcp"][t], np.float64)
            k = active_plan([p[0] for p in self.plan], t) if self.show_plan else -1
            if k != self._active:
                if self._active >= 0:
                    self._plan_nodes[self._active].visible = False
                if k >= 0:
                    self._plan_nodes[k].visible = True
                self._active = k
        self.step = t

    def set_show_plan(self, show: bool) -> None:
        self.show_plan = bool(show)
        if self.ep is not None:
            self.apply_frame(max(self.step, 0))


def info_text(meta: dict) -> str:
    """One-line instruction and outcome of an episode."""
    outcome = ("success" if meta.get("success")
               else f"failure ({meta.get('failure_reason') or 'unknown'})")
    return f"\"{meta.get('instruction', '')}\" - {outcome}"


def info_markdown(meta: dict, T: int) -> str:
    pert = meta.get("perturbation") or {}
    pert_s = ", ".join(f"{k}={v}" for k, v in pert.items()) or "none"
    return (f"**Instruction:** {meta.get('instruction', '')}  \n"
            f"**Outcome:** {info_text(meta).split(' - ')[-1]}  \n"
            f"seed {meta.get('seed', '?')} · {T} steps · {meta.get('control_hz', '?')} Hz · "
            f"perturbation: {pert_s}")


class ServedLoop:
    """A viser server with one background loop thread: :meth:`start`, :meth:`serve` (until
    Ctrl-C) and :meth:`stop`. Subclasses call :meth:`_open` and define ``_run`` (the loop)."""

    _thread_name = "leapbot-viewer"
    _join_timeout = 5.0

    def _open(self, host: str, port: int, label: str, player, build) -> None:
        """Start the server and ``self.player = player(server)``, then ``build()`` (the GUI);
        the server is stopped again if that fails (a bad episode)."""
        self._stop = threading.Event()
        self._thread = None
        self.server = start_server(host, port, label)
        try:
            self.player = player(self.server)
            build()
        except BaseException:
            stop_server(self.server)
            raise

    @property
    def port(self) -> int:
        return self.server.get_port()

    @property
    def url(self) -> str:
        host = self.server.get_host()
        host = "127.0.0.1" if host in ("0.0.0.0", "") else host
        return f"http://{host}:{self.port}"

    def start(self):
        """Start the loop thread and return self (the server already listens)."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name=self._thread_name, daemon=True)
            self._thread.start()
        return self

    def serve(self) -> None:
        """Serve until Ctrl-C; the loop finishes its current step first."""
        self.start()
        try:
            with contextlib.suppress(KeyboardInterrupt):
                while not self._stop.wait(3600):
                    pass
        finally:
            with contextlib.suppress(KeyboardInterrupt):  # a second Ctrl-C while shutting down
                self.stop()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=self._join_timeout)
            self._thread = None
        stop_server(self.server)


class EpisodeViewer(ServedLoop):
    """A viser server playing episodes of a dataset directory, an episode file or dict.

    ``serve()`` blocks until Ctrl-C; ``start()`` returns at once. ``model``/``signature``
    default to the world of ``leapbot_lite.sim``. ``predicted_tcp``: the contract's list of
    ``(step, (H, 3), R)`` for a single episode, or a dict ``{episode index: list}``.
    """

    def __init__(self, path, host: str = "127.0.0.1", port: int = 0, *, model=None,
                 signature: str | None = None, predicted_tcp=None, episode: int = 0):
        self.source = EpisodeSource(path)
        self._world = model is None   # the sim's world: perturbed cameras can be rebuilt
        if model is None:
            model, signature = world_model(image_size=episode_image_size(self.source.load(episode)))
        self.model, self.signature = model, signature
        self._plans = predicted_tcp if isinstance(predicted_tcp, dict) else {0: predicted_tcp}
        self._lock = threading.RLock()
        self._playing = threading.Event()
        self.episode = -1
        self._open(host, port, "leapbot viewer", lambda server: EpisodePlayer(server, model),
                   lambda: self._build_gui(episode))

    # ------------------------------------------------------------------ GUI
    def _build_gui(self, episode: int) -> None:
        import viser

        gui = self.server.gui
        with gui.add_folder("Episode"):
            self.picker = gui.add_dropdown("episode", self.source.labels,
                                           initial_value=self.source.labels[0])
            self.info = gui.add_markdown("")
        with gui.add_folder("Playback"):
            self.slider = gui.add_slider("step", min=0, max=1, step=1, initial_value=0)
            self.play_button = gui.add_button("Play", icon=viser.Icon.PLAYER_PLAY)
            self.speed = gui.add_dropdown("speed", SPEEDS, initial_value="1x")
            self.loop = gui.add_checkbox("loop", initial_value=True)
            self.plan_box = gui.add_checkbox("predicted tool path", initial_value=True)
        blank = np.zeros((8, 8, 3), np.uint8)
        with gui.add_folder("Cameras"):
            self.images = {v: gui.add_image(blank, label=v, format="jpeg") for v in VIEWS}

        @self.picker.on_update
        def _(_event) -> None:
            self.select_episode(self.source.labels.index(self.picker.value))

        @self.slider.on_update
        def _(_event) -> None:
            if int(self.slider.value) != self.player.step:
                self.set_step(int(self.slider.value))

        @self.play_button.on_click
        def _(_event) -> None:
            self.pause() if self._playing.is_set() else self.play()

        @self.plan_box.on_update
        def _(_event) -> None:
            with self._lock:
                self.player.set_show_plan(self.plan_box.value)

        self.select_episode(episode)

    # ------------------------------------------------------------------ control
    def select_episode(self, i: int) -> None:
        """Load episode ``i`` of the source (clear error for a bad file or another model)."""
        ep = self.source.load(i)
        cams = None
        if self._world:
            cams = perturbed_cameras(ep.get("meta") or {}, episode_image_size(ep))
        with self._lock:
            self.player.load(ep, self._plans.get(i), self.signature, self.source.file(i), cams)
            self.episode = i
            if self.picker.value != self.source.labels[i]:
                self.picker.value = self.source.labels[i]
            self.slider.max = max(self.player.T - 1, 1)
            self.slider.value = 0
            self.info.content = info_markdown(ep.get("meta") or {}, self.player.T)
            self._update_gui_images(0)

    def set_step(self, t: int) -> None:
        """Show step ``t`` (clipped) and move the timeline there."""
        with self._lock:
            self.player.apply_frame(t)
            self._update_gui_images(self.player.step)
            if int(self.slider.value) != self.player.step:
                self.slider.value = self.player.step

    def _update_gui_images(self, t: int) -> None:
        for view, h in self.images.items():
            img = self.player.ep.get(view)
            if img is not None:
                set_image(h, np.asarray(img[t]), self.player.jpegs[view][t])

    def play(self) -> None:
        self._playing.set()
        self.play_button.label, self.play_button.icon = "Pause", "player-pause"

    def pause(self) -> None:
        self._playing.clear()
        self.play_button.label, self.play_button.icon = "Play", "player-play"

    @property
    def playing(self) -> bool:
        return self._playing.is_set()

    def _run(self) -> None:
        while not self._stop.is_set():
            hz = float((self.player.ep.get("meta") or {}).get("control_hz", 10) or 10)
            dt = 1.0 / (hz * float(self.speed.value.rstrip("x")))
            if not self._playing.wait(timeout=0.2):
                continue
            t0 = time.perf_counter()
            nxt = self.player.step + 1
            if nxt >= self.player.T:
                if not self.loop.value:
                    self.pause()
                    continue
                nxt = 0
            self.set_step(nxt)
            self._stop.wait(max(0.0, dt - (time.perf_counter() - t0)))

    def stop(self) -> None:
        self._playing.clear()
        super().stop()
