"""The world and a policy running live, one control step at a time (``leapbot play``).

:class:`PlaySession` holds the environment, the agent and the episode being played: ``reset``
(seed, typed instruction, perturbation), ``step`` (one control step: the agent's action, a
new action chunk when its queue is empty), ``move_fruit`` (a slot of the layout, or a nudge),
and the episode in ``sim.rollout``'s format (``episode()``); finished episodes go to a
:class:`RolloutSaver` (episode files + manifest, written atomically).
``PlayServer`` (``play_gui.py``) puts it in viser; :class:`LivePlayer` draws it.

An instruction is read for the task it names (one fruit and one container of the world); the
fruit and container the world judges success by follow it. One that names no fruit or
container of the world, or is empty, is refused (``ConfigError``, shown on the page); words the
policy was never trained on are reported as a warning.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from leapbot_lite.config import ConfigError, check
from leapbot_lite.viewer.player import EpisodePlayer, encode_jpeg

_WORD = re.compile(r"[a-z0-9]+")
ROW_KEYS = ("third", "wrist", "proprio", "actions", "qpos", "tcp")


def world_instructions(cfg) -> list[str]:
    """The world's own (unperturbed) instruction for every fruit x container pair."""
    from leapbot_lite.sim import props
    from leapbot_lite.sim.perturbations import instruction

    return [instruction(f, c, props.FRUITS[f].colour, 0.0,
                        np.random.default_rng(0))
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
        if (self.dir / "manifest.json").exists():
            self.manifest = read_manifest(self.dir)
        else:
            self.manifest = new_manifest({"kind": self.KIND}, signature)

    def __len__(self) -> int:
        return len(self.manifest["episodes"])

    def save(self, ep: dict) -> Path:
        from leapbot_lite.data.demos import _entry
        from leapbot_lite.data.episodes import episode_filename, write_episode, write_manifest

        i = max((e["index"] for e in self.manifest["episodes"]), default=-1) + 1
        path = self.dir / episode_filename(i)
        info = write_episode(path, ep)
        self.manifest["episodes"].append(_entry(i, ep["meta"], info))
        write_manifest(self.dir, self.manifest)
        return path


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
        step, pos, R = plan
        node = self._add_plan(step, pos, R)
        self.plan.append((step, pos, R))
        self._plan_nodes.append(node)
        self._nodes.append(node)
        self.apply_frame(self.T - 1)

