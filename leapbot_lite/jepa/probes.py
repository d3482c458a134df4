"""Linear probes of frozen features (paper, Table ``tab:probe_ablation``).

The paper probes its encoder before and after mixed-domain Stage I adaptation for three
targets and reports MSE: Act. (the action), Dyn. (environment dynamics) and Prop.
(proprioception). Here, per control step ``t`` of an episode:

* features: the frozen encoder's tokens of the clip ending at ``t`` for *both* cameras,
  average-pooled to a ``pool x pool`` grid (``pool = 1``: one mean token) and concatenated
  (``2 * pool^2 * d`` numbers);
* targets: ``a_t`` (7), ``p_{t+1} - p_t`` (7, the next-step proprio change) and ``p_t`` (7);
* probe: closed-form ridge regression ``W = (X^T X + lambda n I)^{-1} X^T Y`` on standardised
  features, ``lambda`` chosen on validation episodes carved from the training episodes, then
  refit on all of them; MSE on *held-out episodes* (never seen by Stage I either).

Targets are standardised per dimension with the training episodes' mean and std (MSE 1.0 =
predicting the training mean); the paper's MSEs are in its own units, so only the relative
improvement ``(base - adapted) / base`` compares with it. ``experiments.probe_table`` writes
the table.
"""

from __future__ import annotations

import copy
import logging
import time
from dataclasses import asdict, dataclass

import numpy as np
import torch
import torch.nn.functional as F

from leapbot_lite.config import check
from leapbot_lite.jepa.features import FeatureExtractor, load_feature_extractor

log = logging.getLogger(__name__)

TARGETS = ("act", "dyn", "prop")
PAPER = {  # Table tab:probe_ablation: Base JEPA, + Mixed-Domain PT
    "base": {"act": 0.0437, "dyn": 4.96e-3, "prop": 4.60e-3},
    "adapted": {"act": 0.0417, "dyn": 3.08e-3, "prop": 3.29e-3},
}
LAMBDAS = (1e-4, 1e-3, 1e-2, 1e-1, 1.0, 10.0)


@dataclass
class ProbeConfig:
    pool: int = 4  # tokens average-pooled to a pool x pool grid per view
    held_out: float = 0.2  # same split as stage jepa-lora (so test episodes are unseen)
    split_seed: int = 0
    val_fraction: float = 0.2  # of the training episodes, for choosing lambda
    max_train_episodes: int = 60
    max_test_episodes: int = 20
    step_stride: int = 1
    lambdas: tuple[float, ...] = LAMBDAS

    def __post_init__(self):
        self.lambdas = tuple(self.lambdas)
        check(self.pool >= 1, "pool", ">= 1", self.pool)
        check(0 < self.val_fraction < 1, "val_fraction", "in (0, 1)", self.val_fraction)
        check(self.step_stride >= 1, "step_stride", ">= 1", self.step_stride)

    @classmethod
    def preset(cls, scale: str) -> "ProbeConfig":
        if scale == "toy":
            return cls(pool=2, max_train_episodes=12, max_test_episodes=4)
        return cls(max_train_episodes=40, max_test_episodes=50, step_stride=2)


def clip_indices(length: int, t: int) -> np.ndarray:
    """(L, t) frame indices of the clip ending at each step (first frame repeated)."""
    steps = np.arange(length)[:, None] + np.arange(-t + 1, 1)[None]
    return np.clip(steps, 0, length - 1)


def pool_tokens(z: torch.Tensor, grid_hw: tuple[int, int], pool: int) -> torch.Tensor:
    """z (b, t', n, d) -> (b, pool*pool*d): mean over time, average-pool of the h x w grid."""
    b, t, n, d = z.shape
    h, w = grid_hw
    z = z.mean(1).transpose(1, 2).reshape(b, d, h, w)
    return F.adaptive_avg_pool2d(z, pool).flatten(1)


def episode_features(encode, ep: dict, frames_per_clip: int, pool: int,
                     rows: np.ndarray | None = None) -> np.ndarray:
    """(len(rows), 2 * pool^2 * d) features of the given steps (default all) of an episode."""
    idx = clip_indices(len(ep["third"]), frames_per_clip)
    if rows is not None:
        idx = idx[rows]
    feats = []
    for view in ("third", "wrist"):
        clips = ep[view][idx]  # (L, t, H, W, 3)
        z = encode(clips)  # (L, t', n, d)
        g = int(round(z.shape[2] ** 0.5))
        feats.append(pool_tokens(z, (g, g), pool))
    return torch.cat(feats, 1).numpy()


def mean_pool_of(x: np.ndarray, pool: int, views: int = 2) -> np.ndarray:
    """Features of ``episode_features(..., pool)`` (n, views * d * pool^2) -> the same with
    ``pool = 1`` (n, views * d): the mean over each view's pool x pool cells."""
    return x.reshape(len(x), views, -1, pool * pool).mean(-1).reshape(len(x), -1)


def pixel_encode(clips: np.ndarray, cells: int = 8) -> torch.Tensor:
    """A reference 'encoder': the last frame average-pooled to cells x cells RGB -> (L, 1, n, 3)."""
    x = torch.from_numpy(np.ascontiguousarray(clips[:, -1])).permute(0, 3, 1, 2).float() / 255
    x = F.adaptive_avg_pool2d(x, cells)  # (L, 3, c, c)
    return x.flatten(2).transpose(1, 2)[:, None]


def episode_targets(ep: dict) -> dict[str, np.ndarray]:
    """act a_t, dyn p_{t+1} - p_t, prop p_t for t = 0..L-2 (the last step has no next state)."""
    p, a = ep["proprio"].astype(np.float64), ep["actions"].astype(np.float64)
    return {"act": a[:-1], "dyn": p[1:] - p[:-1], "prop": p[:-1]}


def effective_rank(x: np.ndarray) -> float:
    """exp(entropy) of the normalised singular-value energy of centred rows (collapse check)."""
    s = np.linalg.svd(x - x.mean(0), compute_uv=False) ** 2
    p = s / max(s.sum(), 1e-12)
    return float(np.exp(-(p * np.log(p + 1e-12)).sum()))


def pooled_features(encoder, clips: np.ndarray) -> np.ndarray:
    """An encoder's mean-pooled features (n, d) of ``clips`` (n, t, H, W, 3) uint8 (the encoder
    is copied, not changed)."""
    z = FeatureExtractor(copy.deepcopy(encoder), batch_size=64).encode(clips)  # (n, t', h*w, d)
    g = int(round(z.shape[2] ** 0.5))
    return pool_tokens(z, (g, g), 1).numpy()


def pooled_rank(encoder, clips: np.ndarray) -> float:
    """Effective rank of :func:`pooled_features` (the JEPA stages' collapse check)."""
    return round(effective_rank(pooled_features(encoder, clips)), 2)


def episode_clips(source, episodes, view: str, frames_per_clip: int, stride: int = 4) -> np.ndarray:
    """Clips (n, t, H, W, 3) ending at every ``stride``-th step of ``view`` in ``episodes``."""
    out = []
    for i in episodes:
        frames = source.episode(int(i), keys=(view,))[view]
        out.append(frames[clip_indices(len(frames), frames_per_clip)[::stride]])
    return np.concatenate(out)


class Standardiser:
    def __init__(self, x: np.ndarray):
        self.mean = x.mean(0)
        self.std = x.std(0)
        self.std[self.std < 1e-8] = 1.0  # constant dimensions stay 0 after centring

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return (x - self.mean) / self.std


def ridge_path(x: np.ndarray, y: np.ndarray, lambdas) -> list[np.ndarray]:
    """Ridge weights (f+1, k) for each lambda (penalty lambda * n, bias unpenalised), from one
    thin SVD of the centred features: ``W = V diag(s / (s^2 + lambda n)) U^T Y``."""
    xt = torch.from_numpy(x).double()
    yt = torch.from_numpy(y).double()
    n = xt.shape[0]
    xm, ym = xt.mean(0), yt.mean(0)
    u, sv, vh = torch.linalg.svd(xt - xm, full_matrices=False)
    uty = u.T @ (yt - ym)  # (r, k)
    out = []
    for lam in lambdas:
        w = vh.T @ (uty * (sv / (sv ** 2 + lam * n))[:, None])
        b = ym - xm @ w
        out.append(torch.cat([w, b[None]]).numpy())
    return out


def predict(x: np.ndarray, w: np.ndarray) -> np.ndarray:
    return x @ w[:-1] + w[-1]


def fit_probes(x_tr, ys_tr: dict, groups_tr, x_te, ys_te: dict, cfg: ProbeConfig,
               seed: int = 0) -> dict:
    """``{target: {mse, lambda, train_mse}}``: lambda per target chosen on validation
    episodes, refit on all training rows, MSE on the test rows (standardised targets)."""
    xs = Standardiser(x_tr)
    x_tr, x_te = xs(x_tr), xs(x_te)
    names = list(ys_tr)
    stds = [Standardiser(ys_tr[k]) for k in names]
    y_tr = np.concatenate([s(ys_tr[k]) for s, k in zip(stds, names)], 1)
    y_te = np.concatenate([s(ys_te[k]) for s, k in zip(stds, names)], 1)
    cols = np.cumsum([0] + [ys_tr[k].shape[1] for k in names])
    eps = np.unique(groups_tr)
    n_val = max(1, int(len(eps) * cfg.val_fraction))
    val = np.isin(groups_tr, np.random.default_rng(seed).permutation(eps)[:n_val])
    path = ridge_path(x_tr[~val], y_tr[~val], cfg.lambdas)
    err_val = [((predict(x_tr[val], w) - y_tr[val]) ** 2) for w in path]  # per lambda (n_val, k)
    out = {}
    for j, k in enumerate(names):
        c = slice(cols[j], cols[j + 1])
        best = int(np.argmin([e[:, c].mean() for e in err_val]))
        w = ridge_path(x_tr, y_tr[:, c], [cfg.lambdas[best]])[0]
        out[k] = {"mse": float(((predict(x_te, w) - y_te[:, c]) ** 2).mean()),
                  "lambda": cfg.lambdas[best],
                  "train_mse": float(((predict(x_tr, w) - y_tr[:, c]) ** 2).mean())}
    return out


def probe_encoder(encode, frames_per_clip: int, source, train_eps, test_eps,
                  cfg: ProbeConfig) -> dict:
    """All three probes for one encoder: {target: {mse, lambda, train_mse}}."""
    def collect(eps):
        xs, ys, gs = [], {k: [] for k in TARGETS}, []
        for i in eps:
            ep = source.episode(int(i))
            tg = episode_targets(ep)
            rows = np.arange(0, len(ep["third"]) - 1, cfg.step_stride)  # steps with a next state
            xs.append(episode_features(encode, ep, frames_per_clip, cfg.pool, rows))
            for k in TARGETS:
                ys[k].append(tg[k][rows])
            gs.append(np.full(len(rows), i))
        return np.concatenate(xs), {k: np.concatenate(v) for k, v in ys.items()}, np.concatenate(gs)

    x_tr, y_tr, g_tr = collect(train_eps)
    x_te, y_te, _ = collect(test_eps)
    res = fit_probes(x_tr, y_tr, g_tr, x_te, y_te, cfg)
    res["features"] = int(x_tr.shape[1])
    res["effective_rank"] = round(effective_rank(x_tr), 2)
    res["effective_rank_mean_pool"] = round(effective_rank(mean_pool_of(x_tr, cfg.pool)), 2)
    res["rows"] = {"train": int(len(x_tr)), "test": int(len(x_te))}
    return res


def run_probes(base_dir, lora_dir, demos_dir, cfg: ProbeConfig, with_pixels: bool = True) -> dict:
    """Probe table for the base and the LoRA-adapted encoder (plus a raw-pixel reference)."""
    from leapbot_lite.data import EpisodeDir, split_episodes

    d = EpisodeDir(demos_dir)
    train, test = split_episodes(d, held_out=cfg.held_out, seed=cfg.split_seed, only_success=False)
    check(len(train) >= 2 and len(test) >= 1, "demos episodes",
          ">= 3 (2 to train the probe, 1 held out)", len(d))
    train, test = train[: cfg.max_train_episodes], test[: cfg.max_test_episodes]
    out = {"config": asdict(cfg), "episodes": {"train": len(train), "test": len(test)}}
    for name, path in (("base", base_dir), ("adapted", lora_dir)):
        fx = load_feature_extractor(path)
        t0 = time.perf_counter()
        out[name] = probe_encoder(fx.encode, fx.cfg.frames_per_clip, d, train, test, cfg)
        out[name]["seconds"] = round(time.perf_counter() - t0, 1)
        log.info("probes %s: %s", name, {k: out[name][k]["mse"] for k in TARGETS})
    if with_pixels:
        out["pixels"] = probe_encoder(pixel_encode, 1, d, train, test,
                                      ProbeConfig(**{**asdict(cfg), "pool": 8}))
    out["improvement"] = {k: (out["base"][k]["mse"] - out["adapted"][k]["mse"]) / out["base"][k]["mse"]
                          for k in TARGETS}
    out["paper"] = {**PAPER, "improvement": {
        k: (PAPER["base"][k] - PAPER["adapted"][k]) / PAPER["base"][k] for k in TARGETS}}
    out["adapted_better"] = sum(out["improvement"][k] > 0 for k in TARGETS)
    return out


def format_table(res: dict) -> str:
    """Markdown table: ours (standardised MSE) beside the paper's numbers."""
    def row(name, r):
        return (f"| {name} | " + " | ".join(f"{r[k]['mse']:.4f}" for k in TARGETS)
                + f" | {r['effective_rank']:.1f} |")

    p, imp, pimp = res["paper"], res["improvement"], res["paper"]["improvement"]
    lines = ["| Encoder (leapbot-lite, standardised MSE) | Act. | Dyn. | Prop. | feature eff. rank |",
             "|---|---|---|---|---|", row("Base JEPA (suite videos)", res["base"]),
             row("+ Stage I LoRA (UR5, 7:3 views)", res["adapted"])]
    if "pixels" in res:
        lines.append(row("reference: raw pixels 8x8", res["pixels"]))
    lines += ["| Relative improvement (ours) | " + " | ".join(f"{100 * imp[k]:.1f}%" for k in TARGETS) + " | |",
              "", "| Paper (Table tab:probe_ablation, its own units) | Act. | Dyn. | Prop. |",
              "|---|---|---|---|",
              "| Base JEPA | " + " | ".join(f"{p['base'][k]:.3g}" for k in TARGETS) + " |",
              "| + Mixed-Domain PT | " + " | ".join(f"{p['adapted'][k]:.3g}" for k in TARGETS) + " |",
              "| Relative improvement (paper) | " + " | ".join(f"{100 * pimp[k]:.1f}%" for k in TARGETS) + " |"]
    return "\n".join(lines)
