"""Object layout on the table: containers along the far row, fruits in front, optional distractors.

The nominal layout is drawn from the episode's stream; with the ``layout`` perturbation
(severity s > 0) everything is drawn from the layout axis's own stream instead, the placement
region and the container jitter widen with s, and ``round(3 s)`` distractors are added.
"""

from __future__ import annotations

import numpy as np

from leapbot_lite.sim import props

CONTAINER_SLOTS_X = (-0.39, -0.11, 0.17)
CONTAINER_Y = 0.64
FRUIT_REGION = ((-0.36, 0.2), (0.29, 0.45))      # (x range, y range) at severity 0
FRUIT_REGION_WIDE = ((-0.46, 0.3), (0.26, 0.5))   # at severity 1
GAP = 0.025


def _lerp(a, b, s):
    return a + (b - a) * s


def sample_layout(fruits, containers, rng: np.random.Generator, severity: float = 0.0,
                  layout_rng: np.random.Generator | None = None) -> dict:
    """``{"containers": {name: (x, y, yaw)}, "free": {name: (x, y, z, yaw)}}``."""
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
    (x0, x1), (y0, y1) = FRUIT_REGION
    (wx0, wx1), (wy0, wy1) = FRUIT_REGION_WIDE
    box = (_lerp(x0, wx0, s), _lerp(x1, wx1, s), _lerp(y0, wy0, s), _lerp(y1, wy1, s))
    n_distract = int(round(3 * s))
    items = [(f, props.FRUITS[f].radius, props.FRUITS[f].rest_z) for f in fruits]
    items += [(d, 0.035, props.DISTRACTOR_REST_Z[d]) for d in props.DISTRACTORS[:n_distract]]
    for name, radius, z in items:
        for attempt in range(200):
            x, y = rng.uniform(box[0], box[1]), rng.uniform(box[2], box[3])
            if all(np.hypot(x - px, y - py) > radius + pr + GAP for px, py, pr in placed):
                break
        else:
            if name in props.DISTRACTORS:
                continue   # no room: this distractor stays parked off the table
        out["free"][name] = (x, y, z + 0.001, rng.uniform(-np.pi, np.pi))
        placed.append((x, y, radius))
    return out
