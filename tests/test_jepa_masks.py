"""Multi-block masks: disjoint, tube-shaped, seeded, and without the I-JEPA #60 coverage bias."""

import numpy as np
import pytest

from leapbot_lite.config import ConfigError
from leapbot_lite.jepa.masks import BlockSpec, MaskConfig, coverage, sample_mask_set, sample_masks

GRID = (2, 8, 8)  # (t', h, w)


@pytest.mark.parametrize("spec", [BlockSpec(8, (0.15, 0.15)), BlockSpec(2, (0.4, 0.4))])
def test_context_and_target_disjoint_and_tube_shaped(spec):
    rng = np.random.default_rng(0)
    cfg = MaskConfig()
    m = sample_masks(rng, 16, GRID, spec, cfg)
    n_sp = GRID[1] * GRID[2]
    assert m.ctx.shape[0] == m.tgt.shape[0] == 16
    for c, t in zip(m.ctx.numpy(), m.tgt.numpy()):
        assert not set(c) & set(t)
        assert len(set(c)) == len(c) and len(set(t)) == len(t)
        assert c.min() >= 0 and t.max() < GRID[0] * n_sp
        assert (np.diff(c) > 0).all() and (np.diff(t) > 0).all()  # sorted, as the encoder expects
    # Before truncation to the batch minimum the target is the same spatial set at every t'.
    one = sample_masks(np.random.default_rng(1), 1, GRID, spec, cfg)
    t = one.tgt[0].numpy()
    assert set(t[t < n_sp]) == {i - n_sp for i in t[t >= n_sp]}
    c = one.ctx[0].numpy()
    assert len(c) + len(t) == GRID[0] * n_sp  # one sample: every token is context or target
    assert len(c) // GRID[0] >= cfg.min_context


def test_masks_are_seeded():
    cfg = MaskConfig()
    a = sample_mask_set(np.random.default_rng([3, 7]), 8, GRID, cfg)
    b = sample_mask_set(np.random.default_rng([3, 7]), 8, GRID, cfg)
    c = sample_mask_set(np.random.default_rng([3, 8]), 8, GRID, cfg)
    assert all((x[1].ctx == y[1].ctx).all() and (x[1].tgt == y[1].tgt).all() for x, y in zip(a, b))
    assert any(x[1].ctx.shape != y[1].ctx.shape or (x[1].ctx != y[1].ctx).any() for x, y in zip(a, c))
    # The batch is split among the generators (V-JEPA's short- and long-range masks).
    assert [s.stop - s.start for s, _ in a] == [4, 4]


def _spread(freq):
    return freq.max() / freq.min()


def test_every_position_is_targeted_uniformly():
    """ijepa issue #60: with blocks placed only where they fit, border patches are rarely
    targets (and centre patches rarely context). The default placement must be uniform."""
    cfg = MaskConfig.preset("small")
    for k in range(len(cfg.specs)):
        tgt, ctx = coverage(cfg, (1, 8, 8), draws=3000, seed=k, spec_index=k)
        assert tgt.min() > 0.05 and ctx.min() > 0.05  # no position excluded
        assert _spread(tgt) < 1.25, tgt.round(2)
        border = np.r_[tgt[0], tgt[-1], tgt[1:-1, 0], tgt[1:-1, -1]].mean()
        centre = tgt[2:6, 2:6].mean()
        assert abs(border - centre) < 0.05, (border, centre)


def test_coverage_test_detects_the_biased_placement():
    """The same check fails for the 'inside' placement, so the test above can fail."""
    cfg = MaskConfig(specs=MaskConfig.preset("small").specs, placement="inside")
    tgt, _ = coverage(cfg, (1, 8, 8), draws=3000, seed=0)
    assert _spread(tgt) > 2.0
    assert tgt[3:5, 3:5].mean() - tgt[0, 0] > 0.3


def test_bad_mask_config_errors_name_the_field():
    with pytest.raises(ConfigError, match="placement"):
        MaskConfig(placement="centre")
    with pytest.raises(ConfigError, match="scale"):
        BlockSpec(2, (0.5, 1.5))
    with pytest.raises(ConfigError, match="batch_size"):
        sample_mask_set(np.random.default_rng(0), 1, GRID, MaskConfig())
