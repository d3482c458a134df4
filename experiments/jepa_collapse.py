"""Does a term on the base JEPA's pooled clip embeddings stop its collapse?

Trains the small base JEPA (stage ``jepa``: the preset, ``--set`` overrides, ``--steps``) with
one extra loss term on the context encoder's mean-pooled embedding of every clip of the batch,
then prints the effective rank (``jepa.probes.effective_rank``) of mean-pooled features of the
exported target encoder and of the context encoder:

* ``none``: the JEPA objective alone;
* ``pooled-sigreg``: ``w * SIGReg(pooled)`` (LeJEPA's regulariser on the batch's embeddings);
* ``vcreg``: ``w * (25 * mean_k relu(1 - std_k) + sum_{k != l} cov_kl^2 / d)``, VICReg's
  variance and covariance terms on the same embeddings.

Ranks are measured on the third-person and wrist clips (every 4th step) of the last 20 demos
episodes and on 320 suite clips. Command::

    python -m experiments.jepa_collapse --term vcreg --weight 1 --set ema_start=0.99 --out runs/jepa_vcreg
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

TERMS = ("none", "pooled-sigreg", "vcreg")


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

    if term == "none":
        return model
    sig = SIGReg(SIGRegConfig(num_slices=256, seed=model.objective.seed))
    loss = model.loss

    def with_term(batch):
        total, terms = loss(batch)
        pooled = model.encoder(model.inputs(batch)).mean(1)  # (b, d)
        r = sig(pooled, step=model._step) if term == "pooled-sigreg" else vcreg(pooled)
        terms[term] = float(r.detach())
        return total + weight * r, terms

    model.loss = with_term
    return model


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
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    try:
        check(args.term in TERMS, "--term", f"one of {TERMS}", args.term)
        check(args.weight >= 0, "--weight", ">= 0", args.weight)
        torch.set_num_threads(1)
        init = jepa_model.JEPA.__init__

        def patched(self, *a, **k):  # every JEPA the stage builds gets the term
            init(self, *a, **k)
            add_term(self, args.term, args.weight)

        jepa_model.JEPA.__init__ = patched
        suite = pipeline.ensure("suite", "small", progress=False)
        demos = pipeline.ensure("demos", "small", progress=False)
        out = Path(args.out)
        summary = pipeline.run_stage("jepa", "small", out, {"suite": suite},
                                     overrides=parse_assignments(args.set), steps=args.steps,
                                     progress=False, force=True)
        jepa_model.JEPA.__init__ = init
        from leapbot_lite.jepa.stages import load_base_jepa

        res = {"term": args.term, "weight": args.weight, "set": args.set,
               "final_loss": summary["final_loss"], **ranks(load_base_jepa(out), demos, suite)}
    except ConfigError as e:
        print(f"python -m experiments.jepa_collapse: error: {e}", file=sys.stderr)
        return 2
    print(json.dumps(res))
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
