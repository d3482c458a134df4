"""Figures for ``notebooks/00_the_ur5_world``: image grids, filmstrips, dataset statistics.

The array logic is in plain functions; the ``plot_*`` / ``show_*`` functions only draw it with
matplotlib. :func:`perturbation_grid` imports the sim lazily.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np

from leapbot_lite.config import check
from leapbot_lite.data.episodes import EpisodeDir

# ----------------------------------------------------------------------------- array logic


def filmstrip_indices(T: int, n: int) -> list[int]:
    """``n`` evenly spaced frame indices of a ``T``-step episode, first and last included."""
    check(T >= 1 and n >= 1, "T, n", ">= 1", (T, n))
    if n >= T:
        return list(range(T))
    return np.unique(np.round(np.linspace(0, T - 1, n)).astype(int)).tolist()


def tile(images: np.ndarray, pad: int = 2, value: int = 255) -> np.ndarray:
    """``(R, C, H, W, 3)`` uint8 -> one ``(R*H + (R-1)*pad, C*W + (C-1)*pad, 3)`` image."""
    images = np.asarray(images)
    check(
        images.ndim == 5 and images.shape[-1] == 3, "images", "shape (R, C, H, W, 3)", images.shape
    )
    R, C, H, W, _ = images.shape
    out = np.pad(images, ((0, 0), (0, 0), (0, pad), (0, pad), (0, 0)), constant_values=value)
    out = out.transpose(0, 2, 1, 3, 4).reshape(R * (H + pad), C * (W + pad), 3)
    return out[: R * (H + pad) - pad, : C * (W + pad) - pad]


def side_by_side(*images: np.ndarray, pad: int = 2) -> np.ndarray:
    """Equal-sized ``(H, W, 3)`` images in one row, ``pad`` white pixels apart."""
    return tile(np.stack([np.stack(images)]), pad=pad)


def filmstrip(
    episode: dict, n: int = 8, views: tuple[str, ...] = ("third", "wrist"), pad: int = 2
) -> tuple[np.ndarray, list[int]]:
    """One row per view of ``n`` evenly spaced frames: ``(image, frame indices)``."""
    T = len(episode["actions"])
    idx = filmstrip_indices(T, n)
    rows = np.stack([np.asarray(episode[v])[idx] for v in views])  # (V, n, H, W, 3)
    return tile(rows, pad=pad), idx


def dataset_stats(directory: str | Path | EpisodeDir, bins: int = 30) -> dict:
    """Per-episode lengths, success, failure reasons, and per-dimension action statistics.

    Returns ``lengths (E,)``, ``success (E,) bool``, ``failure_reasons`` (reason -> count),
    ``action_min/max/mean/std (7,)`` and ``action_hist``: ``(counts (7, bins), edges (7,
    bins + 1))``, over all episodes.
    """
    d = directory if isinstance(directory, EpisodeDir) else EpisodeDir(directory)
    lengths = np.array(d.lengths(), dtype=int)
    success = np.array([e["success"] for e in d.entries], dtype=bool)
    reasons = Counter(e["failure_reason"] or "unknown" for e in d.entries if not e["success"])
    actions = np.concatenate([d.episode(i, keys=("actions",))["actions"] for i in range(len(d))])
    counts, edges = zip(*(np.histogram(a, bins=bins) for a in actions.T))
    return {
        "episodes": len(d),
        "lengths": lengths,
        "success": success,
        "success_rate": float(success.mean()) if len(d) else 0.0,
        "failure_reasons": dict(reasons),
        "action_min": actions.min(0),
        "action_max": actions.max(0),
        "action_mean": actions.mean(0),
        "action_std": actions.std(0),
        "action_hist": (np.stack(counts), np.stack(edges)),
    }


# ----------------------------------------------------------------------------- world helpers


def perturbation_grid(cfg, seed: int = 0, levels=(0.0, 0.5, 1.0)):
    """First third-person frame of episode ``seed`` for each axis (rows) at each severity
    (columns): ``(images (A, L, H, W, 3) uint8, instructions [[str] * L] * A, axes)``.
    """
    from leapbot_lite.sim import PERTURBATION_AXES as axes
    from leapbot_lite.sim import make_env

    env = make_env(cfg)  # one env (one GL context); the perturbation changes at each reset
    images, texts = [], []
    for axis in axes:
        row, row_text = [], []
        for level in levels:
            env.set_perturbation({axis: float(level)} if level > 0 else None)
            obs = env.reset(seed)
            row.append(obs["third"])
            row_text.append(obs["instruction"])
        images.append(np.stack(row))
        texts.append(row_text)
    env.set_perturbation(None)
    return np.stack(images), texts, axes


# ----------------------------------------------------------------------------- drawing


def show_image(img: np.ndarray, title: str = "", width: float = 10.0):
    import matplotlib.pyplot as plt

    h, w = img.shape[:2]
    fig, ax = plt.subplots(figsize=(width, width * h / w + (0.4 if title else 0)))
    ax.imshow(img, interpolation="nearest")
    ax.set_axis_off()
    if title:
        ax.set_title(title)
    fig.tight_layout()
    return fig


def show_grid(images: np.ndarray, row_labels=(), col_labels=(), cell: float = 1.6):
    """A labelled grid of ``(R, C, H, W, 3)`` images."""
    import matplotlib.pyplot as plt

    R, C = images.shape[:2]
    fig, axs = plt.subplots(R, C, figsize=(cell * C, cell * R), squeeze=False)
    for r in range(R):
        for c in range(C):
            ax = axs[r, c]
            ax.imshow(images[r, c], interpolation="nearest")
            ax.set(xticks=[], yticks=[])
            if r == 0 and c < len(col_labels):
                ax.set_title(str(col_labels[c]), fontsize=9)
            if c == 0 and r < len(row_labels):
                ax.set_ylabel(str(row_labels[r]), fontsize=9)
    fig.tight_layout()
    return fig


def plot_dataset_stats(stats: dict):
    """Episode lengths, success, and the histogram of each action dimension."""
    import matplotlib.pyplot as plt

    names = ["pan", "lift", "elbow", "wrist1", "wrist2", "wrist3", "gripper"]
    fig = plt.figure(figsize=(12, 5.5))
    gs = fig.add_gridspec(2, 7)
    ax = fig.add_subplot(gs[0, :4])
    L, s = stats["lengths"], stats["success"]
    bins = np.arange(L.min(), L.max() + 2) if L.max() - L.min() < 40 else 20
    ax.hist(
        [L[s], L[~s]],
        bins=bins,
        stacked=True,
        label=["success", "failure"],
        color=["tab:green", "tab:red"],
    )
    ax.set_xlabel("episode length (control steps)")
    ax.set_ylabel("episodes")
    ax.legend()
    ax.set_title(f"{stats['episodes']} episodes, success rate {stats['success_rate']:.2f}")
    ax = fig.add_subplot(gs[0, 4:])
    reasons = {"success": int(s.sum()), **stats["failure_reasons"]}
    ax.bar(
        list(reasons),
        list(reasons.values()),
        color=["tab:green"] + ["tab:red"] * (len(reasons) - 1),
    )
    ax.set_title("outcomes")
    counts, edges = stats["action_hist"]
    for j in range(counts.shape[0]):
        ax = fig.add_subplot(gs[1, j])
        ax.stairs(counts[j], edges[j], fill=True)
        ax.set_title(f"{names[j]}\n[{edges[j][0]:.2f}, {edges[j][-1]:.2f}]", fontsize=8)
        ax.ticklabel_format(axis="x", useOffset=False)
        ax.set(xticks=[], yticks=[])
        ax.tick_params(labelsize=7)
    fig.tight_layout()
    return fig


def animation_html(
    frames: np.ndarray, fps: int = 10, max_frames: int = 60, scale: float = 3.0
) -> str:
    """An inline HTML/JS player of ``(T, H, W, 3)`` frames (subsampled to ``max_frames``)."""
    import matplotlib.pyplot as plt
    from matplotlib import animation

    idx = filmstrip_indices(len(frames), max_frames)
    h, w = frames.shape[1:3]
    fig, ax = plt.subplots(figsize=(scale * w / 64, scale * h / 64))
    ax.set_axis_off()
    im = ax.imshow(frames[idx[0]], interpolation="nearest")
    fig.tight_layout(pad=0)

    def update(k):
        im.set_data(frames[idx[k]])
        return (im,)

    anim = animation.FuncAnimation(fig, update, frames=len(idx), interval=1000 / fps, blit=True)
    html = anim.to_jshtml(default_mode="loop")
    plt.close(fig)
    return html
