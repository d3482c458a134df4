"""Does a term on the base JEPA's pooled clip embeddings stop its collapse?

Trains the small base JEPA (stage ``jepa``: the preset, ``--set`` overrides, ``--steps``) with
one extra loss term on the context encoder's mean-pooled embedding of every clip of the batch,
then prints the effective rank (``jepa.probes.effective_rank``) of mean-pooled features of the
exported target encoder and of the context encoder:

* ``none``: the JEPA objective alone;
* ``pooled-sigreg``: ``w * SIGReg(pooled)`` (LeJEPA's regulariser on the batch's embeddings);
* ``pooled-sigreg-std``: the same on the batch-standardised embedding ``(pooled - mean) / std``
  per channel (so the test is not saturated by the embedding's scale);
* ``vcreg``: ``w * (25 * mean_k relu(1 - std_k) + sum_{k != l} cov_kl^2 / d)``, VICReg's
  variance and covariance terms on the same embeddings.

``--suite-appearance A`` trains on suite videos whose look varies per video instead (the small
suite's domains, seeds and actions; :func:`vary_appearance`: colours, skybox, light, camera
tilt at severity ``A``), rendered into ``OUT-suite``; ``--suite-videos N`` sets the videos per
domain. Ranks are measured on the third-person and wrist clips (every 4th step) of the last 20
demos episodes (``--demos DIR``: of that artifact) and on 320 clips of the small preset's
(unvaried) suite. Command::

    python -m experiments.jepa_collapse --term vcreg --weight 1 --set ema_start=0.99 --out runs/jepa_vcreg
    python -m experiments.jepa_collapse --suite-appearance 1 --out runs/jepa_suite_look
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

TERMS = ("none", "pooled-sigreg", "pooled-sigreg-std", "vcreg")


def vcreg(pooled: torch.Tensor) -> torch.Tensor:
    """VICReg's variance hinge (target std 1) and covariance penalty of ``pooled`` (b, d)."""
    z = pooled - pooled.mean(0)
    std = (z.var(0) + 1e-4).sqrt()
    cov = (z.T @ z) / (len(z) - 1)
    off = cov - torch.diag(torch.diag(cov))
    return 25 * torch.relu(1 - std).mean() + off.pow(2).sum() / z.shape[1]


def add_term(model, term: str, weight: float):
    """Wrap ``model.loss`` (a ``jepa.model.JEPA``) so that it adds ``weight`` x ``term``."""
    from leapbot_lite.isae.sigreg import SIGReg, SIGRegConfig
    from leapbot_lite.jepa.model import standardise

    if term == "none":
        return model
    sig = SIGReg(SIGRegConfig(num_slices=256, seed=model.objective.seed))
    loss = model.loss

    def with_term(batch):
        total, terms = loss(batch)
        pooled = model.encoder(model.inputs(batch)).mean(1)  # (b, d)
        if term == "pooled-sigreg-std":  # the library's option: jepa stage sigreg_weight
            pooled = standardise(pooled)
        r = vcreg(pooled) if term == "vcreg" else sig(pooled, step=model._step)
        terms[term] = float(r.detach())
        return total + weight * r, terms

    model.loss = with_term
    return model


def _tilt(rng: np.random.Generator, max_deg: float) -> np.ndarray:
    """A unit quaternion (w, x, y, z): a rotation of up to ``max_deg`` about a random axis."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    half = np.deg2rad(rng.uniform(0, max_deg)) / 2
    return np.concatenate([[np.cos(half)], np.sin(half) * axis])


def vary_appearance(physics, base: dict, rng: np.random.Generator, a: float,
                    camera_id: int) -> None:
    """Redraw the look of ``physics`` from its unvaried ``base`` arrays at severity ``a``.

    Each material's rgb moves a fraction ``a * U(0, 1)`` towards a random colour, each light's
    diffuse colour is scaled by ``U(1 - 0.6a, 1 + 0.4a)`` per channel, the skybox texture by
    ``1 - a + a * U(0, 1.5)`` per channel (re-uploaded to the GL context), and the camera turns
    by up to ``20a`` degrees about a random axis. ``base``: copies of ``mat_rgba``,
    ``light_diffuse``, ``tex_data`` and ``cam_quat`` taken before the first video.
    """
    import mujoco

    m = physics.model
    mix = a * rng.uniform(0, 1, (m.nmat, 1))
    m.mat_rgba[:, :3] = (1 - mix) * base["mat_rgba"][:, :3] + mix * rng.uniform(0, 1, (m.nmat, 3))
    m.light_diffuse[:] = np.clip(
        base["light_diffuse"] * rng.uniform(1 - 0.6 * a, 1 + 0.4 * a, (m.nlight, 3)), 0, 1)
    for t in np.flatnonzero(m.tex_type == mujoco.mjtTexture.mjTEXTURE_SKYBOX):
        ch, adr = int(m.tex_nchannel[t]), int(m.tex_adr[t])
        n = int(m.tex_width[t] * m.tex_height[t]) * ch
        src = base["tex_data"][adr: adr + n].reshape(-1, ch).astype(np.float32)
        tint = 1 - a + a * rng.uniform(0, 1.5, ch)
        m.tex_data[adr: adr + n] = np.clip(src * tint, 0, 255).astype(np.uint8).reshape(-1)
        with physics.contexts.gl.make_current():
            mujoco.mjr_uploadTexture(m.ptr, physics.contexts.mujoco.ptr, int(t))
    quat = np.empty(4)
    mujoco.mju_mulQuat(quat, _tilt(rng, 20 * a), base["cam_quat"][camera_id])
    m.cam_quat[camera_id] = quat


def render_varied_suite(out: Path, appearance: float, videos_per_domain: int | None = None) -> Path:
    """The small suite (its domains, seeds, actions) with :func:`vary_appearance` per video,
    written as a ``suite`` artifact (``<domain>.npz`` + ``manifest.json``) in ``out``."""
    import dataclasses

    from leapbot_lite.io import atomic_write_json
    from leapbot_lite.jepa.suite_videos import SuiteConfig, render_domain

    cfg = SuiteConfig.preset("small")
    if videos_per_domain:
        cfg = dataclasses.replace(cfg, videos_per_domain=videos_per_domain)
    out.mkdir(parents=True, exist_ok=True)
    for domain in cfg.domains:
        state = {}

        def vary(physics, seed, video):
            if not state:  # the unvaried arrays, before the first video's change
                m = physics.model
                state["base"] = {k: getattr(m, k).copy() for k in
                                 ("mat_rgba", "light_diffuse", "tex_data", "cam_quat")}
                state["rng"] = np.random.default_rng([seed, 1])
            vary_appearance(physics, state["base"], state["rng"], appearance, cfg.camera_id)

        videos = render_domain(cfg, domain, show_progress=False, on_reset=vary)
        np.savez_compressed(out / f"{domain}.npz", videos=videos)
    atomic_write_json(out / "manifest.json", {
        "domains": list(cfg.domains), "videos_per_domain": cfg.videos_per_domain,
        "frames_per_video": cfg.frames_per_video, "image_size": cfg.image_size,
        "appearance": appearance})
    return out


def ranks(model, demos_dir: Path, suite_dir: Path) -> dict:
    """Effective ranks of mean-pooled features, target and context encoder (module doc)."""
    from leapbot_lite.data import EpisodeDir
    from leapbot_lite.jepa.probes import episode_clips, pooled_rank
    from leapbot_lite.jepa.suite_videos import ClipDataset, load_suite_videos

    d = EpisodeDir(demos_dir)
    last = list(range(len(d)))[-20:]
    t = model.cfg.frames_per_clip
    videos, _ = load_suite_videos(suite_dir)
    ds = ClipDataset(videos, t)
    pick = np.random.default_rng(0).choice(len(ds), min(320, len(ds)), replace=False)
    sets = {"third": episode_clips(d, last, "third", t), "wrist": episode_clips(d, last, "wrist", t),
            "suite": np.stack([ds[int(i)]["video"] for i in pick])}
    return {name: {k: pooled_rank(enc, clips) for k, clips in sets.items()}
            for name, enc in (("target", model.target_encoder), ("context", model.encoder))}


def main(argv: list[str] | None = None) -> int:
    from leapbot_lite.config import ConfigError, check, parse_assignments
    from leapbot_lite.engine import pipeline
    from leapbot_lite.jepa import model as jepa_model

    ap = argparse.ArgumentParser(prog="python -m experiments.jepa_collapse",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("--term", default="none")
    ap.add_argument("--weight", type=float, default=1.0)
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                    help="override a field of the jepa stage's config (repeatable)")
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--suite-appearance", type=float, default=0.0,
                    help="train on suite videos varied per video at this severity "
                         "(0: the preset's)")
    ap.add_argument("--suite-videos", type=int, default=None, help="videos per suite domain")
    ap.add_argument("--demos", default=None,
                    help="a demos artifact whose last 20 episodes give the UR5 clips (default: "
                         "the small preset's demos stage)")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    try:
        check(args.term in TERMS, "--term", f"one of {TERMS}", args.term)
        check(args.weight >= 0, "--weight", ">= 0", args.weight)
        check(0 <= args.suite_appearance <= 1, "--suite-appearance", "in [0, 1]",
              args.suite_appearance)
        check(args.suite_videos is None or args.suite_videos >= 1, "--suite-videos", ">= 1",
              args.suite_videos)
        check(args.demos is None or (Path(args.demos) / "manifest.json").is_file(), "--demos",
              "a demos artifact directory (with manifest.json)", args.demos)
        torch.set_num_threads(1)
        init = jepa_model.JEPA.__init__

        def patched(self, *a, **k):  # every JEPA the stage builds gets the term
            init(self, *a, **k)
            add_term(self, args.term, args.weight)

        jepa_model.JEPA.__init__ = patched
        suite = pipeline.ensure("suite", "small", progress=False)
        demos = (Path(args.demos) if args.demos
                 else pipeline.ensure("demos", "small", progress=False))
        out = Path(args.out)
        train_suite = suite
        if args.suite_appearance > 0 or args.suite_videos:
            train_suite = render_varied_suite(out.parent / (out.name + "-suite"),
                                              args.suite_appearance, args.suite_videos)
        summary = pipeline.run_stage("jepa", "small", out, {"suite": train_suite},
                                     overrides=parse_assignments(args.set), steps=args.steps,
                                     progress=False, force=True)
        jepa_model.JEPA.__init__ = init
        from leapbot_lite.jepa.stages import load_base_jepa

        res = {"term": args.term, "weight": args.weight, "set": args.set,
               "suite_appearance": args.suite_appearance, "suite_videos": args.suite_videos,
               "final_loss": summary["final_loss"],
               "effective_rank_training_suite": summary["effective_rank_suite"],
               **ranks(load_base_jepa(out), demos, suite)}
    except ConfigError as e:
        print(f"python -m experiments.jepa_collapse: error: {e}", file=sys.stderr)
        return 2
    print(json.dumps(res))
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
