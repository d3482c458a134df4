"""Notebook-00 figure logic: frame choice, tiling, dataset statistics (synthetic data)."""

import numpy as np
import pytest

from leapbot_lite.config import ConfigError
from leapbot_lite.data.demos import generate_demos
from leapbot_lite.data.episodes import EpisodeDir
from leapbot_lite.data.plots import dataset_stats, filmstrip, filmstrip_indices, side_by_side, tile
from tests.data_synthetic import SyntheticConfig, synthetic_backend


def test_filmstrip_indices():
    assert filmstrip_indices(10, 4) == [0, 3, 6, 9]
    assert filmstrip_indices(3, 8) == [0, 1, 2]
    assert filmstrip_indices(1, 5) == [0]
    with pytest.raises(ConfigError):
        filmstrip_indices(0, 3)


def test_tile_layout():
    imgs = np.zeros((2, 3, 4, 5, 3), np.uint8)
    for r in range(2):
        for c in range(3):
            imgs[r, c] = 10 * r + c + 1
    out = tile(imgs, pad=1)
    assert out.shape == (2 * 4 + 1, 3 * 5 + 2, 3)
    assert out[0, 0, 0] == 1 and out[5, 6, 0] == 12 and out[4, 0, 0] == 255  # pad row
    with pytest.raises(ConfigError, match="images"):
        tile(np.zeros((3, 4, 5, 3)))
    a, b = np.zeros((4, 5, 3), np.uint8), np.ones((4, 5, 3), np.uint8)
    row = side_by_side(a, b, pad=3)
    assert (
        row.shape == (4, 13, 3) and row[0, 4, 0] == 0 and row[0, 6, 0] == 255 and row[0, 8, 0] == 1
    )


def test_filmstrip_and_stats(tmp_path):
    generate_demos(
        tmp_path, SyntheticConfig(), episodes=5, seed=0, progress=False, backend=synthetic_backend()
    )
    d = EpisodeDir(tmp_path)
    ep = d.episode(1)
    img, idx = filmstrip(ep, n=4, pad=0)
    assert idx[0] == 0 and idx[-1] == len(ep["actions"]) - 1
    assert img.shape == (2 * 8, len(idx) * 8, 3)
    assert img[0, 8 * 2, 0] == ep["third"][idx[2]][0, 0, 0]  # frame index stamped in pixel (0,0)
    s = dataset_stats(d, bins=5)
    assert s["lengths"].tolist() == d.lengths()
    assert s["success"].tolist() == [d.meta(i)["success"] for i in range(5)]
    assert s["failure_reasons"] == {"timeout": 5 - len(d.successful())}
    acts = np.concatenate([d.episode(i)["actions"] for i in range(5)])
    np.testing.assert_allclose(s["action_max"], acts.max(0))
    counts, edges = s["action_hist"]
    assert counts.shape == (7, 5) and edges.shape == (7, 6) and (counts.sum(1) == len(acts)).all()
