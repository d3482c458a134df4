"""Ridge probes: recover a linear map, standardised MSE, lambda chosen on validation episodes."""

import numpy as np
import pytest
import torch

from leapbot_lite.jepa.probes import (PAPER, ProbeConfig, clip_indices, effective_rank,
                                      episode_targets, fit_probes, format_table, mean_pool_of,
                                      pool_tokens, ridge_path)


def test_ridge_recovers_a_linear_map():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(400, 20))
    w = rng.normal(size=(20, 3))
    y = x @ w + 2.0
    (w_hat,) = ridge_path(x, y, [1e-8])
    assert np.allclose(w_hat[:-1], w, atol=1e-4) and np.allclose(w_hat[-1], 2.0, atol=1e-4)
    # More features than rows (the dual regime) still gives a finite, shrunk solution.
    (w_big,) = ridge_path(rng.normal(size=(30, 100)), rng.normal(size=(30, 2)), [1.0])
    assert np.isfinite(w_big).all() and w_big.shape == (101, 2)


def test_fit_probes_standardised_mse_and_chance_level():
    rng = np.random.default_rng(1)
    groups = np.repeat(np.arange(10), 30)
    x = rng.normal(size=(300, 8))
    ys = {"lin": x[:, :2] * 100.0, "noise": rng.normal(size=(300, 2))}  # units don't matter
    x_te = rng.normal(size=(100, 8))
    ys_te = {"lin": x_te[:, :2] * 100.0, "noise": rng.normal(size=(100, 2))}
    r = fit_probes(x, ys, groups, x_te, ys_te, ProbeConfig())
    assert r["lin"]["mse"] < 1e-3
    assert 0.8 < r["noise"]["mse"] < 1.3  # unpredictable target: ~1 = predicting the mean
    assert r["noise"]["lambda"] >= r["lin"]["lambda"]  # validation picks more shrinkage for noise


def test_targets_clips_and_pooling():
    p = np.cumsum(np.ones((5, 7), np.float32), 0)
    a = np.arange(35, dtype=np.float32).reshape(5, 7)
    t = episode_targets({"proprio": p, "actions": a})
    assert t["dyn"].shape == (4, 7) and np.allclose(t["dyn"], 1.0)
    assert np.allclose(t["prop"], p[:-1]) and np.allclose(t["act"], a[:-1])
    assert clip_indices(4, 2).tolist() == [[0, 0], [0, 1], [1, 2], [2, 3]]  # clip ends at t
    z = torch.arange(2 * 1 * 16 * 3, dtype=torch.float32).view(2, 1, 16, 3)
    assert pool_tokens(z, (4, 4), 1).shape == (2, 3)
    assert torch.allclose(pool_tokens(z, (4, 4), 1), z.mean((1, 2)))
    assert pool_tokens(z, (4, 4), 2).shape == (2, 12)
    assert effective_rank(np.random.default_rng(0).normal(size=(500, 4))) > 3.5
    assert effective_rank(np.outer(np.arange(50.0), np.ones(4))) == pytest.approx(1.0, abs=1e-3)


def test_table_shows_ours_beside_the_paper():
    mk = lambda v: {k: {"mse": v} for k in ("act", "dyn", "prop")} | {"effective_rank": 3.0}  # noqa: E731
    res = {"base": mk(0.5), "adapted": mk(0.4), "improvement": {k: 0.2 for k in ("act", "dyn", "prop")},
           "paper": {**PAPER, "improvement": {"act": 0.046, "dyn": 0.379, "prop": 0.285}}}
    md = format_table(res)
    assert "20.0%" in md and "37.9%" in md and "0.0437" in md and "0.5000" in md


def test_mean_pool_of_pooled_features_is_the_one_token_pool():
    z = torch.randn(3, 2, 16, 5, generator=torch.Generator().manual_seed(0))  # (b, t', n, d)
    two_views = lambda pool: torch.cat([pool_tokens(z, (4, 4), pool)] * 2, 1).numpy()  # noqa: E731
    assert np.allclose(mean_pool_of(two_views(2), 2), two_views(1), atol=1e-6)
    assert np.allclose(mean_pool_of(two_views(4), 4), two_views(1), atol=1e-6)
