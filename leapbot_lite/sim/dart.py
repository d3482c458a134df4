"""Noise-injected demonstrations (DART, Laskey et al. 2017; not in the paper): the executed
actions are perturbed during collection, the stored actions stay the expert's own, so the data
holds displaced states labelled with the way back (against compounding error and the "copycat"
shortcut of behaviour cloning).

A burst adds a fixed offset ``delta ~ N(0, sigma^2 I)`` (rad, per arm joint) to the executed
joint targets for ``L ~ U{min_len..max_len}`` control steps (ramped in over two steps); a burst
starts at each quiet step with probability ``p_start``. The gripper is never perturbed, and the
expert does not see the push (it keeps its own commanded pose).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from leapbot_lite.config import check


@dataclass(frozen=True)
class ActionNoise:
    """Burst noise on the executed joint targets (see module doc). ``sigma = 0`` is off."""

    sigma: float = 0.0     # rad, std of a burst's per-joint offset
    p_start: float = 0.05  # probability that a burst starts at a quiet step
    min_len: int = 3       # burst length, control steps
    max_len: int = 8

    def __post_init__(self):
        check(isinstance(self.sigma, (int, float)) and 0 <= self.sigma <= 0.5, "sigma",
              "a number in [0, 0.5] (rad)", self.sigma)
        check(isinstance(self.p_start, (int, float)) and 0 < self.p_start <= 1, "p_start",
              "a probability in (0, 1]", self.p_start)
        check(isinstance(self.min_len, int) and self.min_len >= 1, "min_len", "an int >= 1",
              self.min_len)
        check(isinstance(self.max_len, int) and self.max_len >= self.min_len, "max_len",
              f"an int >= min_len ({self.min_len})", self.max_len)

    @property
    def enabled(self) -> bool:
        return self.sigma > 0

    def episode(self, seed: int) -> BurstNoise:
        """The noise process of the episode with scene seed ``seed`` (a function of it only)."""
        return BurstNoise(self, seed)


class BurstNoise:
    """One episode's noise: ``noise(action) -> executed action`` (``action`` (7,), unchanged)."""

    def __init__(self, cfg: ActionNoise, seed: int):
        self.cfg, self.rng = cfg, np.random.default_rng([int(seed), 7])
        self.left, self.k, self.offset, self.on = 0, 0, np.zeros(6), False

    def __call__(self, action: np.ndarray) -> np.ndarray:
        c = self.cfg
        out = np.array(action, dtype=np.float32, copy=True)
        if c.sigma == 0:
            self.on = False
            return out
        if self.left == 0 and self.rng.random() < c.p_start:
            self.left = int(self.rng.integers(c.min_len, c.max_len + 1))
            self.offset, self.k = self.rng.standard_normal(6) * c.sigma, 0
        self.on = self.left > 0
        if self.on:
            self.k += 1
            self.left -= 1
            out[:6] += (self.offset * min(1.0, self.k / 2)).astype(np.float32)
        return out
