"""Object layout on the table: containers along the far row, fruits in front, optional distractors.

The nominal layout is drawn from the episode's stream; with the ``layout`` perturbation
(severity s > 0) everything is drawn from the layout axis's own stream instead, the placement
region and the jitters widen with s, and ``round(3 s)`` distractors are added.

Fruits (``fruit_layout``, a ``WorldConfig`` field):

* ``"slots"`` (the default): the fruits are shuffled over four fixed slots in a row and
  jittered by +-2 cm, yaw within +-27 degrees, as LIBERO's fixed initial states with small noise
  (LIBERO-plus perturbs the layout from there, as our ``layout`` axis does: jitter
  +-(2 + 10 s) cm, yaw up to +-180 degrees at s = 1);
* ``"uniform"``: anywhere in the fruit region, any yaw (docs/experiments.md compares the two).
"""

from __future__ import annotations

import numpy as np

from leapbot_lite.config import check
from leapbot_lite.sim import props

CONTAINER_SLOTS_X = (-0.39, -0.11, 0.17)
CONTAINER_Y = 0.64
FRUIT_REGION = ((-0.36, 0.2), (0.29, 0.45))      # (x range, y range) at severity 0
FRUIT_REGION_WIDE = ((-0.46, 0.3), (0.26, 0.5))   # at severity 1
GAP = 0.025
FRUIT_SLOTS_X = (-0.30, -0.14, 0.02, 0.18)
FRUIT_SLOT_Y = 0.37
FRUIT_JITTER = 0.02                                # m, at severity 0 (+ 0.10 m at severity 1)
FRUIT_LAYOUTS = ("slots", "uniform")


def _slot_draw(rng: np.random.Generator, slot_x: float, s: float, box) -> tuple:
    """A fruit's (x, y, yaw) around its slot at severity ``s``, clipped into ``box``."""
    j = FRUIT_JITTER + 0.10 * s
    x = float(np.clip(slot_x + rng.uniform(-j, j), box[0], box[1]))
    y = float(np.clip(FRUIT_SLOT_Y + rng.uniform(-j, j), box[2], box[3]))
    return x, y, rng.uniform(-np.pi, np.pi) * (0.15 + 0.85 * s)


def sample_layout(fruits, containers, rng: np.random.Generator, severity: float = 0.0,
                  layout_rng: np.random.Generator | None = None,
                  fruit_layout: str = "uniform") -> dict:
    """``{"containers": {name: (x, y, yaw)}, "free": {name: (x, y, z, yaw)}}``."""
    check(fruit_layout in FRUIT_LAYOUTS, "fruit_layout", f"one of {FRUIT_LAYOUTS}", fruit_layout)
    check(fruit_layout != "slots" or len(fruits) <= len(FRUIT_SLOTS_X), "fruits",
          f"at most {len(FRUIT_SLOTS_X)} with fruit_layout='slots'", len(fruits))
    s = float(severity)
    if s > 0 and layout_rng is not None:
        rng = layout_rng
    slots = list(CONTAINER_SLOTS_X)
    order = rng.permutation(len(slots))
    jitter = 0.02 + 0.05 * s
    placed: list[tuple[float, float, float]] = []   # (x, y, radius)
    out = {"containers": {}, "free": {}}
    for i, name in enumerate(containers):
        x = slots[order[i % len(slots)]] + rng.uniform(-jitter, jitter)
        y = CONTAINER_Y + rng.uniform(-jitter, jitter) + (0.0 if i < len(slots) else 0.2)
        yaw = rng.uniform(-np.pi, np.pi) * (0.15 + 0.85 * s)
        out["containers"][name] = (x, y, yaw)
        placed.append((x, y, props.CONTAINERS[name].radius))
    box = tuple(a + (b - a) * s for nominal, wide in zip(FRUIT_REGION, FRUIT_REGION_WIDE)
                for a, b in zip(nominal, wide))   # (x0, x1, y0, y1), widened with s
    n_distract = round(3 * s)
    items = [(f, props.FRUITS[f].radius, props.FRUITS[f].rest_z) for f in fruits]
    items += [(d, 0.035, props.DISTRACTOR_REST_Z[d]) for d in props.DISTRACTORS[:n_distract]]
    fruit_slot = {}
    if fruit_layout == "slots":
        order = rng.permutation(len(FRUIT_SLOTS_X))
        fruit_slot = {f: FRUIT_SLOTS_X[order[i]] for i, f in enumerate(fruits)}
    for name, radius, z in items:
        for attempt in range(200):
            if name in fruit_slot:
                x, y, yaw = _slot_draw(rng, fruit_slot[name], s, box)
            else:
                x, y = rng.uniform(box[0], box[1]), rng.uniform(box[2], box[3])
                yaw = None
            if all(np.hypot(x - px, y - py) > radius + pr + GAP for px, py, pr in placed):
                break
        else:
            if name in props.DISTRACTORS:
                continue   # no room: this distractor stays parked off the table
        out["free"][name] = (x, y, z + 0.001, rng.uniform(-np.pi, np.pi) if yaw is None else yaw)
        placed.append((x, y, radius))
    return out
