"""UR5 clips for Stage I: both cameras at the paper's 7:3 third-person : wrist ratio.

Paper, "Training Paradigm", Stage I: "For multi-camera datasets, we maintain a fixed
third-person-to-wrist-view ratio of 7:3". :class:`RobotClipDataset` holds every clip start of
the third-person view and a seeded random subset of ``3/7`` as many wrist clips.
"""

from __future__ import annotations

import numpy as np
import torch

from leapbot_lite.config import check

VIEWS = ("third", "wrist")


def load_view_frames(source, episodes: list[int]) -> dict[str, list[np.ndarray]]:
    """``{"third": [(T_i, H, W, 3) uint8, ...], "wrist": [...]}`` for the given episodes."""
    out = {v: [] for v in VIEWS}
    for i in episodes:
        ep = source.episode(int(i), keys=VIEWS)
        for v in VIEWS:
            check(ep[v].dtype == np.uint8 and ep[v].ndim == 4, f"episode {i}.{v}",
                  "uint8 (T, H, W, 3)", (ep[v].dtype, ep[v].shape))
            out[v].append(ep[v])
    return out


class RobotClipDataset(torch.utils.data.Dataset):
    """``ds[i] -> {"video": uint8 (t, H, W, 3), "view": 0|1}`` at a ``ratio`` of third:wrist.

    ``start_stride`` keeps every k-th clip start (neighbouring clips are near-duplicates).
    """

    def __init__(self, frames: dict[str, list[np.ndarray]], frames_per_clip: int,
                 ratio: tuple[int, int] = (7, 3), start_stride: int = 1, seed: int = 0):
        check(len(ratio) == 2 and ratio[0] > 0 and ratio[1] >= 0, "ratio",
              "(third > 0, wrist >= 0)", ratio)
        check(start_stride >= 1, "start_stride", ">= 1", start_stride)
        self.frames, self.t = frames, frames_per_clip
        starts = [(e, s) for e, v in enumerate(frames["third"])
                  for s in range(0, max(len(v) - frames_per_clip + 1, 0), start_stride)]
        check(len(starts) > 0, "episodes", f"at least one episode with >= {frames_per_clip} frames",
              [len(v) for v in frames["third"]])
        n_wrist = int(round(len(starts) * ratio[1] / ratio[0]))
        rng = np.random.default_rng(seed)
        pick = rng.choice(len(starts), size=n_wrist, replace=n_wrist > len(starts))
        self.index = [(0, e, s) for e, s in starts] + [(1, *starts[j]) for j in sorted(pick)]

    def __len__(self) -> int:
        return len(self.index)

    def view_counts(self) -> tuple[int, int]:
        w = sum(v for v, _, _ in self.index)
        return len(self.index) - w, w

    def __getitem__(self, i: int) -> dict:
        v, e, s = self.index[i]
        clip = self.frames[VIEWS[v]][e][s:s + self.t]
        return {"video": torch.from_numpy(np.ascontiguousarray(clip)), "view": v}
