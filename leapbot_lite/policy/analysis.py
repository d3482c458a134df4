"""What notebook 04 shows about a trained policy: loss curves, sampled chunks against the
expert's, and the future head's imagined latents (appendix "Future Semantic Head") decoded back
to JEPA tokens as token-PCA images.
"""

from __future__ import annotations

from pathlib import Path

import torch
import torch.nn.functional as F
from torch.utils.data import default_collate

from leapbot_lite.config import check
from leapbot_lite.engine.trainer import read_metrics
from leapbot_lite.mot.flow import layer_norm

TERMS = ("action", "semantic", "future", "object", "total")  # "object": policy.objects


def read_curves(policy_dir: str | Path) -> dict[str, list[tuple[int, float]]]:
    """``{term: [(step, value)]}`` and ``{"eval/term": ...}`` from a policy's ``metrics.jsonl``."""
    path = Path(policy_dir) / "metrics.jsonl"
    check(path.exists(), "policy_dir", "a trained policy (metrics.jsonl)", str(policy_dir))
    curves: dict[str, list[tuple[int, float]]] = {}
    for rec in read_metrics(path):
        for k, v in rec.items():
            if k.split("/")[-1] in TERMS:
                curves.setdefault(k, []).append((rec["step"], float(v)))
    return curves


def plot_curves(curves: dict, axes=None, label: str = ""):
    """One panel per loss term (log scale), train solid, held-out dashed."""
    import matplotlib.pyplot as plt

    terms = [t for t in TERMS if t in curves]
    if axes is None:
        _, axes = plt.subplots(1, len(terms), figsize=(3.2 * len(terms), 2.8))
    for ax, t in zip(axes, terms):
        for key, style in ((t, "-"), (f"eval/{t}", "--")):
            if key in curves:
                s, v = zip(*curves[key])
                ax.plot(s, v, style, label=f"{label} {'held-out' if '/' in key else 'train'}".strip())
        ax.set_title(f"L_{t}" if t != "total" else "L_train (weighted sum)")
        ax.set_xlabel("step")
        ax.set_yscale("log")
    axes[0].legend(fontsize=7)
    return axes


def heldout_dataset(model, latents_dir: str | Path | None = None):
    """Held-out windows of a ``load_policy`` model: its latent dataset's held-out episodes, or
    every window of ``latents_dir`` (``fresh_heldout``, for a shipped policy)."""
    from leapbot_lite.policy.latents import LatentDataset

    if latents_dir is not None:
        return LatentDataset(latents_dir)
    rec = model.record
    return LatentDataset(rec["latents"]["path"], episodes=rec["split"]["heldout"])


def fresh_heldout(policy_dir: str | Path, out: str | Path, episodes: int = 4, seed: int = 0,
                  show_progress: bool = False) -> Path:
    """Record ``episodes`` expert episodes on held-out scenes (``eval_seeds``) in the world of
    the policy at ``policy_dir`` and encode them with its own JEPA and ISAE into
    ``out/latents`` (returned; resumes what exists)."""
    from leapbot_lite.data.demos import generate_demos
    from leapbot_lite.evaluation.evaluate import eval_seeds, policy_world
    from leapbot_lite.policy.latents import META, LatentsConfig, build_latent_dataset
    from leapbot_lite.policy.stages import load_policy, policy_source

    out, policy_dir = Path(out), Path(policy_dir)
    lat = out / "latents"
    if (lat / META).exists():
        return lat
    model = load_policy(policy_dir)
    rec = model.record
    generate_demos(out / "demos", policy_world(policy_dir), episodes,
                   seed=eval_seeds(seed, episodes)[0], progress=show_progress)
    r = rec["latents"]
    cfg = LatentsConfig(horizon=r["horizon"], future_k=r["future_k"], views=tuple(r["views"]),
                        obs_clip=r.get("obs_clip", "repeat"))
    build_latent_dataset(out / "demos", policy_source(policy_dir, rec, "encoder"),
                         policy_source(policy_dir, rec, "isae"), lat, cfg,
                         model._text_encoder, show_progress=show_progress,
                         text_record=rec["text_encoder"])
    return lat


def frames_for(ds, episode: int, step: int, view: str = "third"):
    """A window's current and future (k steps ahead) demo frames ``(H, W, 3)``."""
    from leapbot_lite.data import EpisodeDir

    meta = ds.meta
    video = EpisodeDir(meta["sources"]["demos"]["path"]).episode(int(episode), keys=(view,))[view]
    return video[int(step)], video[min(int(step) + meta["config"]["future_k"], len(video) - 1)]


def spaced_batch(ds, n: int, full_chunks: bool = False) -> dict:
    """``n`` evenly spaced windows (with ``full_chunks``: only windows with no padded step)."""
    pool = torch.arange(len(ds))
    if full_chunks and bool(ds.w["action_mask"].all(1).any()):
        pool = pool[ds.w["action_mask"].all(1)]
    idx = pool[torch.linspace(0, len(pool) - 1, min(n, len(pool))).round().long().unique()]
    return default_collate([ds[int(i)] for i in idx])


@torch.no_grad()
def heldout_chunks(model, ds, n: int = 4, seed: int = 0) -> dict:
    """Sampled (cached) vs expert chunks ``(n, H, 7)`` in real units, ``mask``, ``episode``,
    ``step`` on ``n`` evenly spaced unpadded windows of ``ds``."""
    b = spaced_batch(ds, n, full_chunks=True)
    z = model.sample_normalized(b["z_obs"], model.batch_context(b),
                                generator=torch.Generator().manual_seed(seed))
    return {"pred": model.decode_actions(z, b["proprio"]), "expert": b["actions"],
            "mask": b["action_mask"], "episode": b["episode"], "step": b["step"]}


@torch.no_grad()
def sampler_gap(model, ds, n: int = 64, seed: int = 0) -> dict:
    """Cached against joint sampling of the same noise on ``n`` windows of ``ds``: ``rel`` =
    ||a_cached - a_joint|| / ||a_joint|| (0 with the ``parity`` mask), and each one's joint
    MSE against the expert."""
    b = spaced_batch(ds, n, full_chunks=True)
    ctx = model.batch_context(b)
    out = {s: model.sample_normalized(b["z_obs"], ctx, sampler=s,
                                      generator=torch.Generator().manual_seed(seed))
           for s in ("cached", "joint")}
    rel = (out["cached"] - out["joint"]).norm() / out["joint"].norm().clamp_min(1e-12)
    mse = {k: float((model.decode_actions(v, b["proprio"])[..., :6]
                     - b["actions"][..., :6]).pow(2).mean()) for k, v in out.items()}
    return {"rel": float(rel), "cached_mse": mse["cached"], "joint_mse": mse["joint"],
            "windows": int(len(b["z_obs"]))}


def plot_chunks(chunks: dict, joints=range(7)):
    """Rows = windows, columns = action dimensions; expert solid, sampled dashed."""
    import matplotlib.pyplot as plt

    joints = list(joints)
    n = len(chunks["pred"])
    fig, axes = plt.subplots(n, len(joints), figsize=(1.9 * len(joints), 1.5 * n), squeeze=False)
    names = [f"q{j}" for j in range(6)] + ["grip"]
    for i in range(n):
        valid = chunks["mask"][i]
        for c, j in enumerate(joints):
            ax = axes[i, c]
            ax.plot(chunks["expert"][i, valid, j], "k.-", lw=1.5, ms=3, label="expert")
            ax.plot(chunks["pred"][i, valid, j], "C1.--", lw=1.5, ms=3, label="sampled")
            ax.tick_params(labelsize=6)
            if i == 0:
                ax.set_title(names[j], fontsize=8)
        axes[i, 0].set_ylabel(f"ep {int(chunks['episode'][i])}\nt={int(chunks['step'][i])}",
                              fontsize=7)
    axes[0, 0].legend(fontsize=6)
    fig.tight_layout()
    return fig


@torch.no_grad()
def imagined_future(model, ds, n: int = 3) -> dict:
    """``z_obs, z_fut, z_hat (n, v, t, h, w, d_z)`` (:func:`future_latents`), ``episode``,
    ``step`` for ``n`` windows of ``ds``."""
    b = spaced_batch(ds, n)
    z_hat = future_latents(model, b["z_obs"], model.batch_context(b))
    return {"z_obs": b["z_obs"], "z_fut": b["z_fut"], "z_hat": z_hat, "episode": b["episode"],
            "step": b["step"]}


@torch.no_grad()
def future_latents(model, z_obs: torch.Tensor, ctx) -> torch.Tensor:
    """The future head's latents k steps after ``z_obs (b, v, t, h, w, d_z)``, rescaled per
    token to the current observation's mean and std (``L_future`` compares LN'd latents)."""
    mot = model.mot
    a = torch.zeros(len(z_obs), mot.cfg.horizon, mot.cfg.action_dim)
    t = torch.zeros(len(z_obs))
    out = mot(z_obs, None, a, None, t, ctx)  # anchors see only anchors
    mu, sd = z_obs.mean(-1, keepdim=True), z_obs.std(-1, keepdim=True, unbiased=False)
    return layer_norm(out["z_future_hat"]) * sd + mu


@torch.no_grad()
def future_head_error(model, ds, n: int = 256) -> dict:
    """``L_future`` of the head on ``n`` windows of ``ds``, against ``copy``: the same loss
    with the current latents as the prediction."""
    b = spaced_batch(ds, n)
    z_hat = future_latents(model, b["z_obs"], model.batch_context(b))  # LN undoes its rescale
    return {"head": float(F.smooth_l1_loss(layer_norm(z_hat), layer_norm(b["z_fut"]))),
            "copy": float(F.smooth_l1_loss(layer_norm(b["z_obs"]), layer_norm(b["z_fut"]))),
            "windows": len(b["z_obs"])}


@torch.no_grad()
def token_pca_images(isae, latents: list[torch.Tensor], grid) -> list[torch.Tensor]:
    """ISAE-decode each ``(t, h, w, d_z)`` latent and project its JEPA tokens on the first 3
    principal components of all panels together -> RGB ``(h, w, 3)`` in [0, 1]."""
    t, h, w = grid
    toks = [isae.decode(z.reshape(1, t * h * w, -1).float())[0] for z in latents]  # (n, D)
    allt = torch.cat(toks)
    mean = allt.mean(0)
    _, _, V = torch.pca_lowrank(allt - mean, q=3, center=False)
    proj = [(x - mean) @ V[:, :3] for x in toks]
    cat = torch.cat(proj)
    lo, hi = cat.quantile(0.02, dim=0), cat.quantile(0.98, dim=0)
    return [((p - lo) / (hi - lo).clamp_min(1e-6)).clamp(0, 1).reshape(t, h, w, 3)[0] for p in proj]
