"""Closed-loop episodes rolled out in worker processes.

An evaluation episode depends only on its scene seed, the perturbation and the agent (which
re-seeds its sampler from the scene seed at every reset), so episodes can run in any order and
process. Every rollout runs PyTorch on :data:`EVAL_THREADS` threads, so the results are the same
bytes whatever ``workers`` is.
"""

from __future__ import annotations

import dataclasses
import json
import multiprocessing
from collections.abc import Iterator
from typing import Callable

EVAL_THREADS = 1  # torch intra-op threads of every rollout (results independent of workers)

_W: dict = {}  # a pool process's state: make_agent, world, {perturbation key: (env, agent)}


@dataclasses.dataclass(frozen=True)
class AgentFactory:
    """``make_agent(env)`` for a trained policy: picklable (workers rebuild it from the
    checkpoint path), loads the policy once per process, returns that one agent."""

    checkpoint: str
    execute: int | None = None
    euler_steps: int | None = None
    seed: int = 0
    temperature: float | None = None
    sampler: str = "cached"

    def __call__(self, env):
        agent = _AGENTS.get(self)
        if agent is None:
            from leapbot_lite.evaluation.agent import WorldActionAgent

            agent = _AGENTS[self] = WorldActionAgent(
                self.checkpoint, execute=self.execute, steps=self.euler_steps, seed=self.seed,
                temperature=self.temperature, sampler=self.sampler)
        return agent


_AGENTS: dict[AgentFactory, object] = {}


def _key(perturb: dict | None) -> str:
    return json.dumps(perturb or {}, sort_keys=True)


def _env_agent(state: dict, perturb: dict | None):
    """The (env, agent) of ``state`` for ``perturb``, built on first use."""
    key = _key(perturb)
    if key not in state["envs"]:
        from leapbot_lite.sim import make_env

        env = make_env(state["world"], perturb=perturb or {})
        state["envs"][key] = (env, state["make_agent"](env))
    return state["envs"][key]


def _run(state: dict, job: tuple[int, int, dict, bool]) -> tuple[int, dict]:
    """Roll out scene ``seed``; the full episode when ``record``, else its ``meta`` only."""
    from leapbot_lite.sim import rollout

    index, seed, perturb, record = job
    env, agent = _env_agent(state, perturb)
    ep = rollout(env, agent, seed, record=record)
    return index, (ep if record else {"meta": ep["meta"]})


def _init(make_agent: Callable, world_cfg) -> None:
    """Pool process initialiser: die with the parent, one torch thread, empty env cache."""
    import torch

    from leapbot_lite.data.demos import _die_with_parent

    _die_with_parent()
    torch.set_num_threads(EVAL_THREADS)
    _W.update(make_agent=make_agent, world=world_cfg, envs={})


def _episode(job: tuple[int, int, dict, bool]) -> tuple[int, dict]:
    return _run(_W, job)


class RolloutPool:
    """``workers`` spawned processes rolling out episodes of one agent (``make_agent`` must be
    picklable: :class:`AgentFactory` or ``Expert``) in one world, one environment per
    perturbation; ``workers=1`` runs them in this process. A context manager, or :meth:`close`."""

    def __init__(self, make_agent: Callable, world_cfg, workers: int = 1):
        from leapbot_lite.config import check

        check(isinstance(workers, int) and workers >= 1, "workers", "an int >= 1", workers)
        self.make_agent, self.world_cfg, self.workers = make_agent, world_cfg, workers
        self._pool = None
        if workers > 1:
            ctx = multiprocessing.get_context("spawn")  # fresh GL contexts, no forked MuJoCo
            self._pool = ctx.Pool(workers, initializer=_init, initargs=(make_agent, world_cfg))
        self._local = {"make_agent": make_agent, "world": world_cfg, "envs": {}}

    def run(self, seeds: list[int], perturb: dict | None = None,
            record: int = 0) -> Iterator[tuple[int, dict]]:
        """``(i, episode)`` for ``seeds[i]`` in order; the first ``record`` episodes complete
        (images included), the others as ``{"meta": ...}``."""
        jobs = [(i, s, perturb or {}, i < record) for i, s in enumerate(seeds)]
        if self._pool is not None:
            yield from self._pool.imap(_episode, jobs)
            return
        import torch

        previous = torch.get_num_threads()
        torch.set_num_threads(EVAL_THREADS)
        try:
            for job in jobs:
                yield _run(self._local, job)
        finally:
            torch.set_num_threads(previous)

    def agent(self, perturb: dict | None = None):
        """The in-process agent for ``perturb`` (``None`` when the episodes ran in workers)."""
        entry = self._local["envs"].get(_key(perturb))
        return entry[1] if entry else None

    def close(self) -> None:
        if self._pool is not None:
            self._pool.terminate()
            self._pool.join()
            self._pool = None

    def __enter__(self) -> "RolloutPool":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def default_workers() -> int:
    """Evaluation processes: ``$LEAPBOT_EVAL_WORKERS``, else ``min(2, cpu count)``."""
    from leapbot_lite.data.stages import default_workers as workers_from_env

    return workers_from_env("LEAPBOT_EVAL_WORKERS")
