"""Training windows over an episode directory: observation, action chunk, anchor future frames.

For a step ``t`` of an episode of length ``T`` a window holds (paper, "Asymmetric Joint
Denoising": predict the chunk ``a_{t:t+H-1}`` from ``o_t``, regularised by the future semantic
target extracted from frames ``k`` steps ahead)::

    third, wrist               (H_img, W_img, 3) uint8   o_t (current frames)
    future_third, future_wrist (H_img, W_img, 3) uint8   frames at min(t + k, T - 1)
    proprio                    (7,)   float32            s_t
    actions                    (H, 7) float32            a_{t:t+H-1}, padded past the end
    action_mask                (H,)   bool               False where padded (t + j >= T)
    instruction str, episode int, step int

Padded action rows repeat the episode's last action (a "hold" command); the mask is the
authority. ``split_episodes`` splits by *episode* (never by window).
"""

from __future__ import annotations

import bisect
from collections import OrderedDict
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from leapbot_lite.config import check
from leapbot_lite.data.episodes import IMAGE_KEYS, EpisodeDir


def future_index(t: int, T: int, k: int) -> int:
    """Index of the frame ``k`` steps after ``t`` in an episode of ``T`` steps (clamped)."""
    return min(t + k, T - 1)


def action_chunk(actions: np.ndarray, t: int, H: int) -> tuple[np.ndarray, np.ndarray]:
    """``actions (T, A)`` -> ``(chunk (H, A), mask (H,) bool)``: rows ``t..t+H-1``, padded with
    the last action where ``t + j >= T`` (mask False there)."""
    T = len(actions)
    idx = np.arange(t, t + H)
    mask = idx < T
    return actions[np.minimum(idx, T - 1)].copy(), mask


def split_episodes(
    directory: str | Path | EpisodeDir,
    held_out: float = 0.1,
    seed: int = 0,
    only_success: bool = True,
) -> tuple[list[int], list[int]]:
    """Split episode indices into ``(train, held_out)`` by episode, reproducibly.

    ``held_out``: fraction in [0, 1) of the (successful, if ``only_success``) episodes; at least
    one episode is held out when the fraction is positive and there are two or more episodes.
    """
    check(0.0 <= held_out < 1.0, "held_out", "a fraction in [0, 1)", held_out)
    d = directory if isinstance(directory, EpisodeDir) else EpisodeDir(directory)
    pool = d.successful() if only_success else list(range(len(d)))
    n_out = round(held_out * len(pool))
    if held_out > 0 and len(pool) >= 2:
        n_out = min(max(n_out, 1), len(pool) - 1)
    perm = np.random.default_rng(seed).permutation(len(pool))
    return sorted(pool[j] for j in perm[n_out:]), sorted(pool[j] for j in perm[:n_out])


class WindowDataset(Dataset):
    """Every step of the chosen episodes as a training window (see module docstring).

    ``episodes``: indices into the directory; default: all successful episodes (or all, with
    ``only_success=False``). Episodes are loaded lazily and kept in an LRU cache of
    ``cache_episodes`` decoded episodes (None = keep all) per process / DataLoader worker.
    """

    def __init__(
        self,
        path: str | Path,
        horizon: int = 8,
        future_k: int = 4,
        views: tuple[str, ...] = IMAGE_KEYS,
        episodes: list[int] | None = None,
        only_success: bool = True,
        cache_episodes: int | None = 64,
    ):
        check(isinstance(horizon, int) and horizon >= 1, "horizon", "an int >= 1", horizon)
        check(isinstance(future_k, int) and future_k >= 0, "future_k", "an int >= 0", future_k)
        views = tuple(views)
        check(
            all(v in IMAGE_KEYS for v in views) and len(set(views)) == len(views),
            "views",
            f"distinct names from {IMAGE_KEYS}",
            views,
        )
        check(
            cache_episodes is None or cache_episodes >= 1,
            "cache_episodes",
            "None or >= 1",
            cache_episodes,
        )
        self.dir = EpisodeDir(path)
        if episodes is None:
            episodes = self.dir.successful() if only_success else list(range(len(self.dir)))
        episodes = [int(i) for i in episodes]
        bad = [i for i in episodes if not 0 <= i < len(self.dir)]
        check(not bad, "episodes", f"indices in [0, {len(self.dir)})", bad)
        self.horizon, self.future_k, self.views = horizon, future_k, views
        self.episodes = episodes
        self.lengths = [self.dir.meta(i)["steps"] for i in episodes]
        self._starts = np.concatenate([[0], np.cumsum(self.lengths)]).astype(int).tolist()
        self._cache: OrderedDict[int, dict] = OrderedDict()
        self._cache_size = cache_episodes
        self._keys = (*views, "proprio", "actions")

    def __len__(self) -> int:
        return self._starts[-1]

    def locate(self, i: int) -> tuple[int, int]:
        """Window ``i`` -> ``(episode index in the directory, step)``."""
        if not 0 <= i < len(self):
            raise IndexError(f"window index {i} out of range [0, {len(self)})")
        j = bisect.bisect_right(self._starts, i) - 1
        return self.episodes[j], i - self._starts[j]

    def _episode(self, e: int) -> dict:
        ep = self._cache.get(e)
        if ep is None:
            ep = self.dir.episode(e, keys=self._keys)
            self._cache[e] = ep
            if self._cache_size is not None and len(self._cache) > self._cache_size:
                self._cache.popitem(last=False)
        else:
            self._cache.move_to_end(e)
        return ep

    def __getitem__(self, i: int) -> dict:
        e, t = self.locate(int(i))
        ep = self._episode(e)
        T = len(ep["actions"])
        f = future_index(t, T, self.future_k)
        chunk, mask = action_chunk(ep["actions"], t, self.horizon)
        item = {}
        for v in self.views:
            item[v] = torch.from_numpy(ep[v][t].copy())
            item[f"future_{v}"] = torch.from_numpy(ep[v][f].copy())
        item.update(
            proprio=torch.from_numpy(ep["proprio"][t].copy()),
            actions=torch.from_numpy(chunk),
            action_mask=torch.from_numpy(mask),
            instruction=ep["meta"]["instruction"],
            episode=e,
            step=t,
        )
        return item
