"""A synthetic episode source with the ``sim.rollout`` contract, for fast data-layer tests.

It is *not* a simulator: a coloured square drifts across a small image while the "joints"
follow a seeded random walk. It exists so that the episode format, resume logic and
``WindowDataset`` can be tested in milliseconds and without MuJoCo; the real path is
:func:`leapbot_lite.data.demos.sim_backend`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from leapbot_lite.data.demos import Backend


@dataclass
class SyntheticConfig:
    image_size: int = 8
    min_steps: int = 5
    max_steps: int = 12
    nq: int = 9
    fail_every: int = 4  # seeds divisible by this fail (0 = never), to exercise the flag


class SyntheticEnv:
    def __init__(self, cfg: SyntheticConfig, perturb: dict | None = None):
        self.cfg, self.perturb = cfg, dict(perturb or {})

    def model_signature(self) -> str:
        return f"synthetic-{self.cfg.nq}"


class SyntheticAgent:
    def __init__(self, env: SyntheticEnv):
        self.env = env


def synthetic_rollout(
    env: SyntheticEnv, agent: SyntheticAgent, seed: int, max_steps=None, record: bool = True
) -> dict:
    """A rollout-shaped dict whose content is a deterministic function of ``seed``."""
    c = env.cfg
    rng = np.random.default_rng(seed)
    T = int(rng.integers(c.min_steps, c.max_steps + 1))
    S = c.image_size
    third = np.zeros((T, S, S, 3), np.uint8)
    wrist = np.full((T, S, S, 3), 40, np.uint8)
    for t in range(T):
        x = t % S
        third[t, :, x] = (255, 0, 0)
        wrist[t, x, :] = (0, 0, 255)
        third[t, 0, 0] = t  # frame index, so tests can tell frames apart
        wrist[t, 0, 0] = t
    proprio = np.cumsum(rng.normal(0, 0.05, (T, 7)), 0).astype(np.float32)
    actions = (proprio + rng.normal(0, 0.01, (T, 7))).astype(np.float32)
    actions[:, 0] = np.arange(T)  # action t carries t, for window tests
    success = not (c.fail_every and seed % c.fail_every == 0)
    ep = {
        "third": third if record else None,
        "wrist": wrist if record else None,
        "proprio": proprio,
        "actions": actions,
        "qpos": rng.normal(0, 1, (T, c.nq)).astype(np.float32),
        "tcp": rng.normal(0, 0.3, (T, 3)).astype(np.float32),
        "meta": {
            "instruction": f"put fruit {seed % 3} in container {seed % 2}",
            "success": success,
            "failure_reason": None if success else "timeout",
            "seed": seed,
            "perturbation": dict(env.perturb),
            "model_signature": env.model_signature(),
            "control_hz": 10,
            "steps": T,
        },
        "agent_info": [],
    }
    return ep


def synthetic_backend() -> Backend:
    return Backend(make_env=SyntheticEnv, make_agent=SyntheticAgent, rollout=synthetic_rollout)
