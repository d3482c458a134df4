"""Fruit layouts: LIBERO-style slots (shuffled, +-2 cm) by default, the uniform region on
request, and the ``layout`` perturbation widening the slots' jitter."""

import numpy as np
import pytest

from leapbot_lite.config import ConfigError
from leapbot_lite.sim import WorldConfig
from leapbot_lite.sim.layout import (FRUIT_JITTER, FRUIT_REGION, FRUIT_SLOT_Y, FRUIT_SLOTS_X,
                                     sample_layout)

FRUITS, CONTAINERS = WorldConfig().fruits, WorldConfig().containers


def fruit_poses(seed, severity=0.0, fruit_layout="slots"):
    out = sample_layout(FRUITS, CONTAINERS, np.random.default_rng(seed), severity,
                        np.random.default_rng(seed + 1000), fruit_layout)
    return {f: out["free"][f] for f in FRUITS}


def slot_offsets(poses):
    """(slot index, |dx|, |dy|) of each fruit's nearest slot."""
    rows = []
    for x, y, _, _ in poses.values():
        k = int(np.argmin([abs(x - sx) for sx in FRUIT_SLOTS_X]))
        rows.append((k, abs(x - FRUIT_SLOTS_X[k]), abs(y - FRUIT_SLOT_Y)))
    return rows


def test_slots_are_shuffled_and_jittered_by_two_centimetres():
    orders = set()
    for seed in range(60):
        poses = fruit_poses(seed)
        rows = slot_offsets(poses)
        assert sorted(k for k, _, _ in rows) == [0, 1, 2, 3]  # one fruit per slot
        assert all(dx <= FRUIT_JITTER + 1e-9 and dy <= FRUIT_JITTER + 1e-9 for _, dx, dy in rows)
        assert all(abs(p[3]) <= 0.15 * np.pi + 1e-9 for p in poses.values())
        orders.add(tuple(k for k, _, _ in rows))
    assert len(orders) > 12  # many of the 24 orders appear


def test_layout_perturbation_widens_the_slots_and_uniform_stays_available():
    wide = [max(dx for _, dx, _ in slot_offsets(fruit_poses(s, severity=1.0))) for s in range(30)]
    assert max(wide) > 2 * FRUIT_JITTER
    (x0, x1), (y0, y1) = FRUIT_REGION
    yaws = []
    for seed in range(30):
        for x, y, _, yaw in fruit_poses(seed, fruit_layout="uniform").values():
            assert x0 <= x <= x1 and y0 <= y <= y1
            yaws.append(abs(yaw))
    assert max(yaws) > 0.5 * np.pi  # any yaw, unlike the slots
    with pytest.raises(ConfigError, match="fruit_layout"):
        fruit_poses(0, fruit_layout="grid")
    with pytest.raises(ConfigError, match="fruit_layout"):
        WorldConfig(fruit_layout="grid")
    assert WorldConfig.preset("small").fruit_layout == WorldConfig().fruit_layout == "slots"
