"""The world and a policy running live, one control step at a time (``leapbot play``).

:class:`PlaySession` holds the environment, the agent and the episode being played (finished
episodes go to a :class:`RolloutSaver`); :class:`PlayServer` serves it in a viser page, drawn
by :class:`LivePlayer`. A typed instruction sets the task (the fruit and container the world
judges success by); one naming no fruit or container of the world is refused.

One control thread owns the world and the policy (and the renderer's GL context): it runs a
step every ``1 / control_hz`` s while playing and carries out the page's requests between
steps (GUI callbacks only queue them). A step that ends after its start + ``1 / control_hz``
counts as late; the next one starts at once (no burst to catch up).
"""

from __future__ import annotations

import logging
import queue
import re
import time
from collections import deque
from pathlib import Path

import numpy as np

from leapbot_lite.config import ConfigError, check
from leapbot_lite.viewer.episodes import CAMERA_FIELDS
from leapbot_lite.viewer.player import VIEWS, EpisodePlayer, ServedLoop, encode_jpeg, set_image

log = logging.getLogger(__name__)
_WORD = re.compile(r"[a-z0-9]+")
ROW_KEYS = ("third", "wrist", "proprio", "actions", "qpos", "tcp")
NUDGE = {"-x": (-0.02, 0.0), "+x": (0.02, 0.0), "-y": (0.0, -0.02), "+y": (0.0, 0.02)}


def world_instructions(cfg) -> list[str]:
    """The world's own (unperturbed) instruction for every fruit x container pair."""
    from leapbot_lite.sim import props
    from leapbot_lite.sim.perturbations import instruction

    return [instruction(f, c, props.FRUITS[f].colour, 0.0, np.random.default_rng(0))
            for f in cfg.fruits for c in cfg.containers]


def read_instruction(text, fruits, containers, seen_words=None) -> tuple[str, str, list[str]]:
    """``(fruit, container, unseen words)`` named by ``text``; ``ConfigError`` when it is empty
    or does not name exactly one fruit and one container of the world."""
    words = _WORD.findall(str(text or "").lower())
    check(bool(words), "instruction", "a sentence naming a fruit and a container", repr(text))
    joined = f" {' '.join(words)} "
    found = [f for f in fruits if f" {f} " in joined]
    conts = [c for c in containers if f" {c} " in joined]
    unseen = [w for w in dict.fromkeys(words) if seen_words is not None and w not in seen_words]
    hint = f" (never trained on: {', '.join(unseen)})" if unseen else ""
    for names, what in ((found, f"one fruit of this world ({', '.join(fruits)})"),
                        (conts, f"one container ({', '.join(containers)})")):
        if len(names) != 1:
            raise ConfigError(f"instruction: expected {what}, got {text!r}{hint}")
    return found[0], conts[0], unseen


class RolloutSaver:
    """Episodes written to ``directory`` as ``leapbot eval --save`` writes them (episode file,
    then the manifest; both atomic), appending after the episodes already there."""

    KIND = "play"

    def __init__(self, directory, signature: str):
        from leapbot_lite.data.episodes import new_manifest, read_manifest

        self.dir = check_play_dir(directory)
        self.manifest = (read_manifest(self.dir) if (self.dir / "manifest.json").exists()
                         else new_manifest({"kind": self.KIND}, signature))

    def __len__(self) -> int:
        return len(self.manifest["episodes"])

    def save(self, ep: dict) -> Path:
        from leapbot_lite.evaluation.evaluate import save_episode

        i = max((e["index"] for e in self.manifest["episodes"]), default=-1) + 1
        return save_episode(self.dir, self.manifest, i, ep)


def check_play_dir(path, field: str = "--save") -> Path:
    """``path`` for played episodes: new, empty, or an earlier ``leapbot play --save``."""
    from leapbot_lite.evaluation.evaluate import check_kind_dir

    return check_kind_dir(path, field, RolloutSaver.KIND,
                          "the episodes of an earlier 'leapbot play --save'")


class PlaySession:
    """``env`` and ``agent`` (the ``sim.rollout`` protocol) played one control step at a time.

    Not thread-safe: one thread (the control loop) calls every method."""

    def __init__(self, env, agent, seen_instructions=None, saver: RolloutSaver | None = None):
        self.env, self.agent, self.saver = env, agent, saver
        seen = seen_instructions or world_instructions(env.cfg)
        self.seen = list(dict.fromkeys(seen))
        self.seen_words = {w for s in self.seen for w in _WORD.findall(s.lower())}
        self.obs, self.done, self.result = None, True, None
        self.notes: list[str] = []
        self.saved: Path | None = None

    def reset(self, seed: int, instruction: str | None = None, perturb=None) -> dict:
        """A new episode of scene ``seed`` for ``instruction`` (default: the scene's own)."""
        from leapbot_lite.sim import props
        from leapbot_lite.sim.perturbations import axis_rng, instruction as paraphrase

        env = self.env
        task = None
        if instruction is not None:
            task = read_instruction(instruction, env.cfg.fruits, env.cfg.containers,
                                    self.seen_words)
        if perturb is not None:
            env.set_perturbation(perturb)
        obs = env.reset(int(seed))
        notes = []
        if task is not None:
            env.fruit, env.container = task[0], task[1]
            lang = env.perturb.get("language", 0.0)
            env.instruction = (paraphrase(task[0], task[1], props.FRUITS[task[0]].colour, lang,
                                          axis_rng(env.seed, "language"))
                               if lang else " ".join(_WORD.findall(instruction.lower())))
            obs["instruction"] = env.instruction
            if task[2]:
                notes.append(f"words the policy was never trained on: {', '.join(task[2])}")
            elif env.instruction not in self.seen:
                notes.append("not one of the instructions the policy was trained on")
        self.notes = notes
        self.agent.reset(env, obs)
        self.obs, self.done, self.result, self.saved = obs, False, None, None
        self.rows = {k: [] for k in ROW_KEYS}
        self.agent_info: list[dict] = []
        return obs

    @property
    def t(self) -> int:
        return len(self.rows["actions"]) if self.obs is not None else 0

    def set_execute(self, r: int) -> None:
        """R (actions executed per chunk), from the next chunk on (policies only)."""
        if hasattr(self.agent, "execute"):
            self.agent.execute = self.agent.model.execute(int(r))

    def set_euler_steps(self, n: int) -> None:
        from leapbot_lite.evaluation.agent import check_steps

        if hasattr(self.agent, "steps"):
            self.agent.steps = check_steps(int(n))

    def step(self):
        """One control step -> the new chunk's ``(step, tool path (H, 3), R)``, or None."""
        check(not self.done, "step", "a running episode (press reset)", "a finished episode")
        env, obs, t = self.env, self.obs, self.t
        self.rows["tcp"].append(env.tcp_position().astype(np.float32))
        for k in ("third", "wrist", "proprio", "qpos"):
            self.rows[k].append(obs[k])
        a = np.asarray(self.agent.act(obs), dtype=np.float32)
        self.rows["actions"].append(a)
        info = self.agent.step_info() if hasattr(self.agent, "step_info") else {}
        self.agent_info.append(info)
        self.obs, _, self.done, res = env.step(a)
        if self.done:
            self._finish(res)
        if info.get("new_chunk") and "predicted_tcp" in info:
            return t, np.asarray(info["predicted_tcp"], np.float64), int(info["executed"])
        return None

    def _finish(self, res: dict) -> None:
        self.result = {"success": bool(res["success"]),
                       "failure_reason": res["failure_reason"], "steps": self.t}
        if self.saver is not None:
            self.saved = self.saver.save(self.episode())

    def episode(self) -> dict:
        """The steps played so far in ``sim.rollout``'s format (arrays, agent_info, meta)."""
        env, res = self.env, self.result or {}
        check(self.t >= 1, "episode", "at least one step played", self.t)
        ep = {k: np.stack(v) for k, v in self.rows.items()}
        ep["agent_info"] = list(self.agent_info)
        ep["meta"] = {"instruction": env.instruction, "success": bool(res.get("success")),
                      "failure_reason": res.get("failure_reason", "interrupted"),
                      "seed": int(env.seed), "perturbation": dict(env.perturb),
                      "model_signature": env.model_signature(),
                      "control_hz": env.cfg.control_hz, "steps": self.t, "source": "play"}
        return ep

    def move_fruit(self, slot: int | None = None, nudge=(0.0, 0.0)) -> dict:
        """Put the instruction's fruit at layout ``slot`` (swapping with a fruit there), or
        move it by ``nudge`` (dx, dy) m; the agent plans again from the new observation."""
        import mujoco

        from leapbot_lite.sim import props
        from leapbot_lite.sim.layout import FRUIT_REGION_WIDE, FRUIT_SLOT_Y, FRUIT_SLOTS_X

        env = self.env
        check(self.obs is not None, "move_fruit", "an episode (press reset)", "none")
        m, d = env.model, env.data
        here = {f: d.qpos[env.free_qadr[f]:env.free_qadr[f] + 2].copy() for f in env.cfg.fruits}
        old = here[env.fruit]
        if slot is not None:
            check(0 <= slot < len(FRUIT_SLOTS_X), "slot", f"in [0, {len(FRUIT_SLOTS_X)})", slot)
            target = np.array([FRUIT_SLOTS_X[slot], FRUIT_SLOT_Y])
            near = [f for f in here if f != env.fruit and np.linalg.norm(here[f] - target) < 0.07]
            moves = {env.fruit: target, **{f: old for f in near[:1]}}
        else:
            moves = {env.fruit: old + np.asarray(nudge, float)}
        (x0, x1), (y0, y1) = FRUIT_REGION_WIDE
        for f, xy in moves.items():
            a = env.free_qadr[f]
            dof = m.jnt_dofadr[m.body_jntadr[env.body[f]]]
            d.qpos[a:a + 3] = (np.clip(xy[0], x0, x1), np.clip(xy[1], y0, y1),
                               props.FRUITS[f].rest_z + 0.001)
            d.qvel[dof:dof + 6] = 0.0
        mujoco.mj_forward(m, d)
        self.obs = env.observation()
        self.agent.reset(env, self.obs)
        return self.obs


class LivePlayer(EpisodePlayer):
    """An :class:`EpisodePlayer` whose episode grows as it is played: ``begin`` shows the
    first observation, ``add_plan`` a new chunk's tool path, ``show`` the next (or, with
    ``replace``, a changed current) observation."""

    def begin(self, obs: dict, tcp, instruction: str, signature: str, cameras: dict) -> None:
        ep = {"qpos": [obs["qpos"]], "tcp": [tcp], "third": [obs["third"]],
              "wrist": [obs["wrist"]],
              "meta": {"instruction": instruction, "model_signature": signature}}
        self.load(ep, None, signature, "<live episode>", cameras)
        self.label = self._nodes[-1]   # load() adds the instruction label last
        self.set_label(f'"{instruction}" - running')

    def set_label(self, text: str) -> None:
        """Replace the instruction label (a new node: clients do not redraw a changed text)."""
        old = self.label
        self.label = self.server.scene.add_label("/info", text, position=old.position)
        self._nodes[self._nodes.index(old)] = self.label

    def show(self, obs: dict, tcp, replace: bool = False) -> None:
        ep = self.ep
        for k, v in (("qpos", obs["qpos"]), ("tcp", tcp), ("third", obs["third"]),
                     ("wrist", obs["wrist"])):
            ep[k][len(ep[k]) - replace:] = [v]
        for v, jpegs in self.jpegs.items():
            jpegs[len(jpegs) - replace:] = [encode_jpeg(obs[v], self.jpeg_quality)]
        self.T = len(ep["qpos"])
        self.apply_frame(self.T - 1)

    def add_plan(self, plan) -> None:
        node = self._add_plan(*plan)
        self.plan.append(plan)
        self._plan_nodes.append(node)
        self._nodes.append(node)
        self.apply_frame(self.T - 1)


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
        self._open(host, port, "leapbot play", lambda server: LivePlayer(server, env.model),
                   lambda: self._build_gui(seed, env))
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
        from leapbot_lite.sim.perturbations import PERTURBATION_AXES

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
