"""``PlayServer``: a :class:`~leapbot_lite.viewer.play.PlaySession` in a viser page, live.

One control thread owns the world and the policy (and the renderer's GL context): it runs a
step every ``1 / control_hz`` s while playing, and carries out the page's requests (reset,
pause/step, R, Euler steps, perturbation, moving the fruit) between steps; GUI callbacks only
queue a request, so the page stays responsive while the policy computes. A step that ends
after its deadline (its start + ``1 / control_hz``) counts as late; the next one starts at once
(no burst to catch up) and the page says the loop is behind. ``stats`` has the counts
(``leapbot bench play`` reads them).
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections import deque

import numpy as np

from leapbot_lite.config import ConfigError
from leapbot_lite.sim.perturbations import PERTURBATION_AXES
from leapbot_lite.viewer.episodes import CAMERA_FIELDS
from leapbot_lite.viewer.play import LivePlayer, PlaySession, world_instructions
from leapbot_lite.viewer.player import VIEWS, ServedLoop, set_image, start_server, stop_server

log = logging.getLogger(__name__)
NUDGE = {"-x": (-0.02, 0.0), "+x": (0.02, 0.0), "-y": (0.0, -0.02), "+y": (0.0, 0.02)}


class PlayServer(ServedLoop):
    """``env`` + ``agent`` served live at ``url`` (binds ``host``, ``port=0``: a free port)."""

    def __init__(self, env, agent, host: str = "127.0.0.1", port: int = 0, seed: int = 0,
                 seen_instructions=None, saver=None, decoder=None):
        self.session = PlaySession(env, agent, seen_instructions, saver)
        # the latent decoder probe (policy.decoder): draws what the anchor imagines per chunk
        self.decoder = decoder if hasattr(agent, "imagined_future") else None
        self.hz = float(env.cfg.control_hz)
        self.running, self.auto_reset = False, False
        self.stats = {"steps": 0, "late": 0, "step_s": []}
        self._recent: deque = deque(maxlen=20)
        self._requests: queue.Queue = queue.Queue()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.server = start_server(host, port, label="leapbot play")
        try:
            self.player = LivePlayer(self.server, env.model)
            self._build_gui(seed, env)
        except BaseException:
            stop_server(self.server)
            raise
        # the first episode starts on the thread that runs the loop: the renderer's GL
        # context belongs to the thread that made it
        self.request(lambda: self.reset(seed, None))

    # ------------------------------------------------------------------ GUI
    def _build_gui(self, seed: int, env) -> None:
        gui, s, agent = self.server.gui, self.session, self.session.agent
        with gui.add_folder("Task"):
            options = ("(pick one)", *world_instructions(env.cfg))
            self.choices = gui.add_dropdown("world's", options, initial_value=options[0])
            self.text = gui.add_text("instruction", initial_value="")
            self.seed = gui.add_number("seed", initial_value=int(seed), min=0, step=1)
            self.reset_button = gui.add_button("Reset")
            self.message = gui.add_markdown("")
        with gui.add_folder("Run"):
            self.pause_button = gui.add_button("Run")
            self.step_button = gui.add_button("Step")
            H = int(getattr(agent, "horizon", 1))
            self.execute = gui.add_slider("R", min=1, max=max(H, 2), step=1,
                                          initial_value=int(getattr(agent, "execute", 1) or 1),
                                          disabled=not hasattr(agent, "execute"))
            self.euler = gui.add_slider("Euler steps", min=1, max=32, step=1,
                                        initial_value=int(getattr(agent, "steps", None) or 10),
                                        disabled=not hasattr(agent, "steps"))
            self.status = gui.add_markdown("")
            self.rate = gui.add_markdown("")
        with gui.add_folder("Perturbation"):
            self.axis = gui.add_dropdown("axis", PERTURBATION_AXES, initial_value="lighting")
            self.severity = gui.add_slider("severity", min=0.0, max=1.0, step=0.05,
                                           initial_value=0.0)
        with gui.add_folder("Fruit"):
            self.slot = gui.add_dropdown("slot", ("1", "2", "3", "4"), initial_value="1")
            self.slot_button = gui.add_button("Move to slot")
            self.nudge = gui.add_button_group("nudge 2 cm", tuple(NUDGE))
        blank = np.zeros((8, 8, 3), np.uint8)
        with gui.add_folder("Cameras"):
            self.images = {v: gui.add_image(blank, label=v, format="jpeg") for v in VIEWS}
        self.imagined = {}
        if self.decoder is not None:
            k = agent.model.record.get("latents", {}).get("future_k", "k")
            with gui.add_folder(f"Imagined, {k} steps ahead"):
                self.imagined = {v: gui.add_image(blank, label=f"{v} (decoded)", format="jpeg")
                                 for v in VIEWS}
        if s.saver is not None:
            self.saved = gui.add_markdown(f"saving to `{s.saver.dir}`: {len(s.saver)} episode(s)")

        def user(fn):   # a request from the page (not from the server setting a value)
            return lambda event: (self.request(fn) if event.client is not None else None)

        self.choices.on_update(lambda e: setattr(self.text, "value", self.choices.value)
                               if self.choices.value != "(pick one)" else None)
        self.reset_button.on_click(user(lambda: self.reset(int(self.seed.value),
                                                           self.text.value, run=True)))
        self.pause_button.on_click(user(lambda: self.set_running(not self.running)))
        self.step_button.on_click(user(lambda: self.set_running(False) or self.control_step()))
        self.execute.on_update(user(lambda: s.set_execute(int(self.execute.value))))
        self.euler.on_update(user(lambda: s.set_euler_steps(int(self.euler.value))))
        again = user(lambda: self.reset(int(s.env.seed), self.text.value, run=self.running))
        self.axis.on_update(again)
        self.severity.on_update(again)
        self.slot_button.on_click(user(lambda: self._moved(slot=int(self.slot.value) - 1)))
        @self.nudge.on_click
        def _(event) -> None:
            by = NUDGE[event.target.value]
            self.request(lambda: self._moved(nudge=by))

    def request(self, fn) -> None:
        """Run ``fn`` on the control thread, between steps."""
        self._requests.put(fn)

    def _say(self, text: str) -> None:
        self.message.content = text

    # ------------------------------------------------------------------ control thread
    def reset(self, seed: int, instruction: str | None, run: bool = False) -> None:
        s = self.session
        perturb = {self.axis.value: float(self.severity.value)}
        try:
            obs = s.reset(seed, instruction, perturb)
        except ConfigError as e:
            self.set_running(False)
            self._say(f"**Not started:** {e}")
            return
        self.text.value = s.env.instruction
        self._say(" · ".join(f"**Note:** {n}" for n in s.notes))
        cams = {f: np.array(getattr(s.env.model, f)) for f in CAMERA_FIELDS}
        self.player.begin(obs, s.env.tcp_position(), s.env.instruction,
                          s.env.model_signature(), cams)
        self._show_images(obs)
        self._recent.clear()
        self.set_running(run)
        self._show_status()

    def _moved(self, **how) -> None:
        s = self.session
        obs = s.move_fruit(**how)
        self.player.show(obs, s.env.tcp_position(), replace=True)
        self._show_images(obs)

    def set_running(self, run: bool) -> None:
        self.running = bool(run)
        self.pause_button.label = "Pause" if self.running else "Run"

    def control_step(self) -> None:
        s = self.session
        if s.done:
            return
        plan = s.step()
        if plan is not None:
            self.player.add_plan(plan)
            self._show_imagined()
        self.player.show(s.obs, s.env.tcp_position())
        self._show_images(s.obs)
        if s.done:
            self.set_running(self.auto_reset)
            outcome = outcome_text(s.result)
            self.player.set_label(f'"{s.env.instruction}" - {outcome}')
            if s.saved is not None:
                self.saved.content = (f"saving to `{s.saver.dir}`: {len(s.saver)} episode(s), "
                                      f"last {s.saved.name}")
        self._show_status()

    def _show_imagined(self) -> None:
        """The decoded future latents of the chunk just predicted, one image per view."""
        if not self.imagined:
            return
        import torch

        from leapbot_lite.policy.decoder import decode_images

        z = self.session.agent.imagined_future()   # (v, t', h, w, d_z)
        if z is None:
            return
        with torch.no_grad():
            images = decode_images(self.decoder, z[:, 0])   # (v, S, S, 3) uint8
        for view, img in zip(VIEWS, images):
            self.imagined[view].image = img

    def _show_images(self, obs) -> None:
        for v, h in self.images.items():
            set_image(h, obs[v], self.player.jpegs[v][-1])

    def _show_status(self) -> None:
        s = self.session
        outcome = "running" if not s.done else outcome_text(s.result)
        self.status.content = (f"**Instruction:** {s.env.instruction}  \n**Outcome:** {outcome}"
                               f"  \nstep {s.t} / {s.env.cfg.max_steps} · seed {s.env.seed} · "
                               f"{'playing' if self.running else 'paused'}")

    def _show_rate(self, took: float, late: bool) -> None:
        self._recent.append((took, late))
        n_late = sum(x[1] for x in self._recent)
        ms = 1e3 * np.mean([x[0] for x in self._recent])
        flag = f"**Behind the {self.hz:g} Hz control rate**" if n_late else "On time"
        self.rate.content = (f"{flag}: {n_late} of the last {len(self._recent)} steps late, "
                             f"{ms:.0f} ms per step")

    def _do_requests(self) -> None:
        while True:
            try:
                fn = self._requests.get_nowait()
            except queue.Empty:
                return
            try:
                fn()
            except ConfigError as e:
                self._say(f"**Refused:** {e}")
            except Exception as e:   # keep the loop alive; the page says what failed
                log.exception("leapbot play: request failed")
                self._say(f"**Error:** {type(e).__name__}: {e}")

    def run_loop(self, max_steps: int | None = None, paced: bool = True) -> None:
        """The control loop (the thread's; ``bench play`` calls it directly): a step every
        ``1 / hz`` s while running, requests in between; returns after ``max_steps`` steps."""
        dt, start = 1.0 / self.hz, time.perf_counter()
        while not self._stop.is_set() and (max_steps is None or self.stats["steps"] < max_steps):
            self._do_requests()
            if not self.running or self.session.done:
                if self.auto_reset and self.session.done:
                    self.reset(int(self.session.env.seed) + 1, None, run=True)
                    continue
                self._stop.wait(0.02)
                start = time.perf_counter()
                continue
            self.control_step()
            end = time.perf_counter()
            late = end > start + dt
            self.stats["steps"] += 1
            self.stats["late"] += late
            self.stats["step_s"].append(end - start)
            self._show_rate(end - start, late)
            start = max(start + dt, end) if paced else end
            while paced and not self._stop.is_set() and time.perf_counter() < start:
                self._do_requests()
                self._stop.wait(min(0.01, max(0.0, start - time.perf_counter())))

    _thread_name = "leapbot-play"
    _join_timeout = 30.0  # the control thread finishes its step (and any save) first

    def _run(self) -> None:
        self.run_loop()


def outcome_text(result: dict | None) -> str:
    if not result:
        return "running"
    return "success" if result["success"] else f"failure ({result['failure_reason']})"
