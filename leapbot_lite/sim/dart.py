"""Noise-injected demonstrations (DART, Laskey et al. 2017; not in the paper): the executed
actions are perturbed during collection, the stored actions stay the expert's own, so the data
holds displaced states labelled with the way back (against compounding error and the "copycat"
shortcut of behaviour cloning).

A burst adds a fixed offset ``delta ~ N(0, sigma^2 I)`` (rad, per arm joint) to the executed
joint targets for ``L ~ U{min_len..max_len}`` control steps (ramped in over two steps); a burst
starts at each quiet step with probability ``p_start``. The gripper is never perturbed, and the
expert does not see the push (it keeps its own commanded pose).

Forced misses (``miss_p > 0``): with probability ``miss_p`` per episode, from the expert's first
``descend`` until its lift, the shoulder-pan joint is pushed by ``+-miss_pan * U(0.75, 1.25)``
rad (ramped in over four steps, out over four): the grasp misses and the expert's retry is
demonstrated. This needs the agent's phase (``Expert.step_info()["phase"]``; ``rollout`` passes
it).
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
    miss_p: float = 0.0    # probability per episode of a forced miss of the first grasp
    miss_pan: float = 0.15  # rad, mean shoulder-pan push of a forced miss

    def __post_init__(self):
        check(isinstance(self.sigma, (int, float)) and 0 <= self.sigma <= 0.5, "sigma",
              "a number in [0, 0.5] (rad)", self.sigma)
        check(isinstance(self.p_start, (int, float)) and 0 < self.p_start <= 1, "p_start",
              "a probability in (0, 1]", self.p_start)
        check(isinstance(self.min_len, int) and self.min_len >= 1, "min_len", "an int >= 1",
              self.min_len)
        check(isinstance(self.max_len, int) and self.max_len >= self.min_len, "max_len",
              f"an int >= min_len ({self.min_len})", self.max_len)
        check(isinstance(self.miss_p, (int, float)) and 0 <= self.miss_p <= 1, "miss_p",
              "a probability in [0, 1]", self.miss_p)
        check(isinstance(self.miss_pan, (int, float)) and 0 < self.miss_pan <= 0.5, "miss_pan",
              "a number in (0, 0.5] (rad)", self.miss_pan)

    @property
    def enabled(self) -> bool:
        return self.sigma > 0 or self.miss_p > 0

    def episode(self, seed: int) -> BurstNoise:
        """The noise process of the episode with scene seed ``seed`` (a function of it only)."""
        return BurstNoise(self, seed)


class BurstNoise:
    """One episode's noise: ``noise(action, phase) -> executed action`` (``action`` (7,),
    unchanged; ``phase``: the expert's phase after choosing ``action``, for forced misses)."""

    def __init__(self, cfg: ActionNoise, seed: int):
        self.cfg, self.rng = cfg, np.random.default_rng([int(seed), 7])
        self.left, self.k, self.offset, self.on = 0, 0, np.zeros(6), False
        # forced misses draw from their own stream, so the bursts' draws do not depend on miss_p
        self.miss_planned, self.miss_offset = False, 0.0
        if cfg.miss_p > 0:
            miss_rng = np.random.default_rng([int(seed), 8])
            self.miss_planned = bool(miss_rng.random() < cfg.miss_p)
            self.miss_offset = (float(miss_rng.choice([-1.0, 1.0])) * cfg.miss_pan
                                * float(miss_rng.uniform(0.75, 1.25)))
        self.miss_state, self.miss_k, self.missed = "pending", 0, 0

    def _miss(self, phase: str | None) -> np.ndarray | None:
        """The forced-miss offset (6,) for this step, or None when none is active."""
        if not self.miss_planned or self.miss_state == "done":
            return None
        if self.miss_state == "pending" and phase == "descend":
            self.miss_state, self.missed = "on", 1
            self.left = 0   # a random burst in progress gives way
        if self.miss_state == "pending":
            return None
        if self.miss_state == "on" and phase not in ("descend", "grasp"):
            self.miss_state = "off"   # lifting (4.5 cm a step): ramp out over four steps
        self.miss_k = self.miss_k + 1 if self.miss_state == "on" else self.miss_k - 1
        self.miss_k = min(self.miss_k, 4)
        if self.miss_k <= 0:
            self.miss_state = "done"
            return None
        out = np.zeros(6)
        out[0] = self.miss_offset * self.miss_k / 4
        return out

    def __call__(self, action: np.ndarray, phase: str | None = None) -> np.ndarray:
        c = self.cfg
        out = np.array(action, dtype=np.float32, copy=True)
        miss = self._miss(phase)
        if miss is not None:
            self.on = True
            out[:6] += miss.astype(np.float32)
            return out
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
