"""Can the policy's own network find the named fruit in the policy's own latents?

:mod:`~experiments.binding` shows that a one-layer query probe (a soft-argmax over
learnt places) finds the named fruit from the first frame's latents; the policy does not use
that information (docs/experiments.md). This check puts the policy's network, the bare
``WorldActionMoT`` of the small preset fitted to the latents (``policy.model.mot_config_for``;
``--set`` replaces MoTConfig fields), in the probe's place:

* data: the step-0 window of every demo episode of a latent dataset: ISAE latents of both
  views, the instruction's text tokens, proprio zeroed (the home pose is the same in every
  episode); target: the named fruit's table (x, y) at step 0 (from the recorded ``qpos``),
  standardised on the training episodes and written into the first two dimensions of every
  step of an action chunk (the rest zero), so the MoT's action readout is the probe's output;
* training: regression of the velocity at t = 1 (as ``mot.binding_check``'s ``regression``
  runs), AdamW lr 1e-3, betas 0.9 / 0.95, weight decay 0.05, warm-up times cosine, clipping
  1.0, batches of 32 first frames drawn from the training episodes (the last ``n_test``
  episodes are held out);
* variants: ``--model transformer`` trains ``mot.binding_check.PlainTransformer`` instead (a
  plain pre-LN transformer of the same size with learnt places, not the paper's model);
  ``--fruit NAME`` makes the target that fruit's xy whatever the instruction says (no binding:
  can the network localise one fixed fruit in layouts it has not seen?);
* metric: the median distance (m) between predicted and true xy on the held-out episodes and
  on (up to 300) training episodes, at evenly spaced steps, against the mean-position baseline.

The policy sees a step-0 window about twice in its 3000 steps (one window in ~50 per episode);
this check shows it one in every draw, so it measures what the architecture can learn from
these latents when the signal is not diluted.

    python -m experiments.mot_binding --latents DIR --steps 1500 --out PATH
    ... --set depth=2
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import torch

from leapbot_lite.config import check, seed_everything
from leapbot_lite.io import atomic_write_bytes, atomic_write_json
from leapbot_lite.progress import progress


def first_windows(latents_dir, fruit: str | None = None) -> dict:
    """Step-0 windows of a latent dataset: ``z (N, v, t, h, w, d_z)``, ``text (N, n, d)``,
    ``text_mask (N, n)``, ``xy (N, 2)`` of the named fruit (m; of ``fruit`` if given),
    ``episode (N,)``, and the fields ``mot_config_for`` needs (``meta``)."""
    from experiments.binding import first_frames
    from leapbot_lite.policy.latents import LatentDataset

    ds = LatentDataset(latents_dir)
    rows = torch.nonzero(ds.w["step"] == 0).flatten()
    items = [ds[int(i)] for i in rows]
    episodes = [int(it["episode"]) for it in items]
    named = first_frames(latents_dir)  # step-0 xy per demo episode
    if fruit is not None:
        from leapbot_lite.sim import WorldConfig

        fruits = list(WorldConfig.preset().fruits)
        check(fruit in fruits, "fruit", f"one of {fruits}", fruit)
        target = named["every_xy"][:, fruits.index(fruit)]
    else:
        target = named["xy"]
    xy = dict(zip(named["episode"], target))
    return {"z": torch.stack([it["z_obs"] for it in items]).float(),
            "text": torch.stack([it["text"] for it in items]).float(),
            "text_mask": torch.stack([it["text_mask"] for it in items]),
            "xy": torch.stack([xy[e] for e in episodes]), "episode": torch.tensor(episodes),
            "meta": ds.meta, "text_dim": int(ds.text.shape[-1])}


def mot_config(data: dict, **fields):
    """The policy's small-preset MoT fitted to these latents, ``fields`` replaced."""
    from leapbot_lite.policy.model import PolicyConfig, mot_config_for

    meta = data["meta"]
    cfg = mot_config_for(PolicyConfig.preset("small"), meta["d_z"], meta["grid"],
                         len(meta["config"]["views"]), meta["config"]["horizon"],
                         data["text_dim"])
    return dataclasses.replace(cfg, **fields)


MODELS = ("mot", "transformer")


def mot_binding(data: dict, steps: int = 1500, n_test: int = 150, evals: int = 6,
                lr: float = 1e-3, batch_size: int = 32, seed: int = 0, show: bool = True,
                network: str = "mot", **mot_fields) -> dict:
    """Train a fresh MoT (or the plain reference, ``network``) on ``data`` (:func:`first_windows`);
    held-out and train errors at ``evals`` evenly spaced steps."""
    from leapbot_lite.mot import WorldActionMoT
    from experiments.binding_check import (PlainTransformer, optimizer_step,
                                                probe_optimizer, velocity_at_one)

    check(network in MODELS, "network", f"one of {MODELS}", network)
    N = len(data["z"])
    check(0 < n_test < N - 1, "n_test", f"in (0, {N - 1})", n_test)
    check(isinstance(steps, int) and steps >= 1, "steps", "an int >= 1", steps)
    check(isinstance(evals, int) and 1 <= evals <= steps, "evals", f"an int in [1, {steps}]", evals)
    ntr = N - n_test
    cfg = mot_config(data, **mot_fields)
    Y = data["xy"]
    mu, sd = Y[:ntr].mean(0), Y[:ntr].std(0) + 1e-6
    seed_everything(seed)
    model = PlainTransformer(cfg) if network == "transformer" else WorldActionMoT(cfg)

    def chunk(b):  # the predicted action chunk (b, H, A)
        if network == "transformer":
            return model(b["z"], b["context"])
        return -velocity_at_one(model, b)

    opt, sched = probe_optimizer(model, lr, steps)

    def batch(idx):
        n = len(idx)
        acts = torch.zeros(n, cfg.horizon, cfg.action_dim)
        acts[:, :, :2] = ((Y[idx] - mu) / sd)[:, None]
        ctx = {"text": data["text"][idx], "text_mask": data["text_mask"][idx],
               "proprio": torch.zeros(n, cfg.proprio_dim)}
        return {"z": data["z"][idx], "context": ctx, "actions": acts}

    @torch.no_grad()
    def error(idx) -> float:
        model.eval()
        pred = chunk(batch(idx))[:, :, :2].mean(1) * sd + mu
        model.train()
        return float((pred - Y[idx]).norm(dim=1).median())

    held, train_rows = torch.arange(ntr, N), torch.arange(min(ntr, 300))
    g = torch.Generator().manual_seed(seed + 1)
    at = {round(steps * (i + 1) / evals) for i in range(evals)}
    log = []
    for step in progress(range(1, steps + 1), desc="MoT binding (real latents)", enable=show):
        b = batch(torch.randint(ntr, (batch_size,), generator=g))
        loss = (chunk(b) - b["actions"]).pow(2).mean()  # the MoT regresses u^a(t=1) = -a
        optimizer_step(model, opt, sched, loss)
        if step in at:
            log.append({"step": step, "loss": round(float(loss.detach()), 4),
                        "heldout_error_m": round(error(held), 4),
                        "train_error_m": round(error(train_rows), 4)})
    base = float((Y[ntr:] - mu).norm(dim=1).median())
    return {"model": network, "steps": steps, "n_train": ntr, "n_test": n_test, "lr": lr,
            "batch_size": batch_size, "seed": seed, "mot_fields": mot_fields,
            "mean_baseline_m": round(base, 4), "log": log}


def write_report(result: dict, out: Path, command: str) -> list[Path]:
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fields = "".join(f", {k}={v}" for k, v in result["mot_fields"].items()) or " (preset)"
    name = {"mot": "MoT", "transformer": "plain transformer"}[result.get("model", "mot")]
    target = (f"xy of the {result['fruit']}, whatever the instruction names"
              if result.get("fruit") else "named fruit's xy")
    lines = ["# Can the policy's MoT find the named fruit in its own latents?", "",
             f"Command: `{command}`", "",
             (f"Step-0 windows, {result['n_train']} train / {result['n_test']} held-out episodes; "
              f"{name}{fields}, seed {result['seed']}. Median error of the {target} in m; "
              f"mean-position baseline {result['mean_baseline_m']:.3f} m; a grasp needs ~0.02 m. "
              "Module docstring: `experiments/mot_binding.py`."), "",
             "| step | train loss | held-out error (m) | train error (m) |", "|---|---|---|---|"]
    lines += [f"| {e['step']} | {e['loss']} | {e['heldout_error_m']} | {e['train_error_m']} |"
              for e in result["log"]]
    atomic_write_json(out.with_suffix(".json"), {"command": command, **result})
    atomic_write_bytes(out.with_suffix(".md"), ("\n".join(lines) + "\n").encode())
    return [out.with_suffix(".json"), out.with_suffix(".md")]


def main(argv=None) -> int:
    from experiments.binding_check import mot_overrides

    ap = argparse.ArgumentParser(prog="python -m experiments.mot_binding",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--latents", required=True, help="a 'latents' stage artifact directory")
    ap.add_argument("--steps", type=int, default=1500)
    ap.add_argument("--evals", type=int, default=6)
    ap.add_argument("--n-test", type=int, default=150)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="FIELD=VALUE",
                    help="override a MoTConfig field (e.g. depth=2); repeatable")
    ap.add_argument("--model", default="mot", choices=MODELS)
    ap.add_argument("--fruit", default=None, help="target this fruit's xy (no binding)")
    ap.add_argument("--out", default="runs/mot_binding")
    argv = sys.argv[1:] if argv is None else list(argv)
    args = ap.parse_args(argv)
    data = first_windows(args.latents, args.fruit)
    fields = mot_overrides(args.sets, "small")
    result = mot_binding(data, args.steps, args.n_test, min(args.evals, args.steps),
                         seed=args.seed, network=args.model, **fields)
    result["fruit"] = args.fruit
    command = " ".join(["python -m experiments.mot_binding", *argv])
    for p in write_report(result, Path(args.out), command):
        print(p)
    print(json.dumps(result["log"][-1]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
