"""WindowDataset: action chunks with a pad mask, future frame indices, splits (synthetic data)."""

import numpy as np
import pytest
import torch

from leapbot_lite.config import ConfigError
from leapbot_lite.data.demos import generate_demos
from leapbot_lite.data.episodes import EpisodeDir
from tests.data_synthetic import SyntheticConfig, synthetic_backend
from leapbot_lite.data.windows import WindowDataset, action_chunk, future_index, split_episodes


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("demos")
    generate_demos(
        out, SyntheticConfig(), episodes=8, seed=1, progress=False, backend=synthetic_backend()
    )
    return out


def test_action_chunk_and_future_index():
    a = np.arange(5 * 7, dtype=np.float32).reshape(5, 7)
    chunk, mask = action_chunk(a, 3, 4)
    assert mask.tolist() == [True, True, False, False]
    np.testing.assert_array_equal(chunk[:2], a[3:5])
    np.testing.assert_array_equal(chunk[2:], a[[4, 4]])  # padding repeats the last action
    assert [future_index(t, 5, 2) for t in range(5)] == [2, 3, 4, 4, 4]
    assert future_index(1, 5, 0) == 1


def test_windows_cover_every_step_with_masks(demo_dir):
    H, k = 4, 3
    ds = WindowDataset(demo_dir, horizon=H, future_k=k)
    d = EpisodeDir(demo_dir)
    assert ds.episodes == d.successful()
    assert len(ds) == sum(d.lengths()[i] for i in d.successful())
    seen = set()
    for i in range(len(ds)):
        w = ds[i]
        e, t = w["episode"], w["step"]
        T = d.meta(e)["steps"]
        seen.add((e, t))
        assert w["third"].shape == (8, 8, 3) and w["third"].dtype == torch.uint8
        assert w["actions"].shape == (H, 7) and w["action_mask"].dtype == torch.bool
        # synthetic frames carry their index in pixel (0, 0); actions carry t in column 0
        assert int(w["third"][0, 0, 0]) == t and int(w["wrist"][0, 0, 0]) == t
        assert int(w["future_third"][0, 0, 0]) == min(t + k, T - 1)
        assert int(w["future_wrist"][0, 0, 0]) == min(t + k, T - 1)
        valid = [t + j < T for j in range(H)]
        assert w["action_mask"].tolist() == valid
        assert w["actions"][:, 0].tolist() == [float(min(t + j, T - 1)) for j in range(H)]
        assert w["instruction"] == d.meta(e)["instruction"]
    assert seen == {(e, t) for e in d.successful() for t in range(d.meta(e)["steps"])}
    with pytest.raises(IndexError):
        ds[len(ds)]


def test_views_episodes_and_collate(demo_dir):
    ds = WindowDataset(
        demo_dir, horizon=2, future_k=1, views=("wrist",), episodes=[0, 2], cache_episodes=1
    )
    w = ds[0]
    assert "third" not in w and "future_wrist" in w
    assert {ds.locate(i)[0] for i in range(len(ds))} == {0, 2}
    batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=3)))
    assert batch["actions"].shape == (3, 2, 7) and len(batch["instruction"]) == 3
    assert len(WindowDataset(demo_dir, only_success=False)) == sum(EpisodeDir(demo_dir).lengths())


def test_bad_arguments(demo_dir):
    for kw, field in [
        ({"horizon": 0}, "horizon"),
        ({"future_k": -1}, "future_k"),
        ({"views": ("top",)}, "views"),
        ({"episodes": [99]}, "episodes"),
    ]:
        with pytest.raises(ConfigError, match=field):
            WindowDataset(demo_dir, **kw)


def test_split_by_episode(demo_dir):
    d = EpisodeDir(demo_dir)
    train, held = split_episodes(d, held_out=0.25, seed=0)
    assert not set(train) & set(held) and sorted(train + held) == d.successful()
    assert len(held) >= 1
    assert split_episodes(demo_dir, 0.25, seed=0) == (train, held)
    all_train, none = split_episodes(d, held_out=0.0, only_success=False)
    assert none == [] and all_train == list(range(len(d)))
    with pytest.raises(ConfigError, match="held_out"):
        split_episodes(d, held_out=1.0)
