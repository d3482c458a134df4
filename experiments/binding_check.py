"""Can the MoT learn to find a named object at all? A synthetic check, no simulator, no encoders.

Without the object loss, the closed-loop policy reaches for the average place. This check asks
the same of the bare ``WorldActionMoT`` on data where nothing else can fail:

* scene: ISAE-like latents ``z (b, V, t, h, w, d_z)`` of standard Gaussian noise; in view 0,
  ``n_objects`` objects, each a fixed random code (amplitude 2, one per name) added at a distinct
  random cell; the instruction ``"put the <name> in the basket"`` names one of them (offline text
  encoder); ``named=False`` places only the named object (then the text is not needed);
* target: an action chunk ``(b, H, A)`` whose first two dimensions are the named object's
  column and row scaled to [-1.7, 1.7] at every step (about unit variance), the rest zero;
* training: fresh scenes every step (unlimited data: this measures learnability, not
  generalisation), the policy preset's AdamW settings (lr 1e-3, betas 0.9 / 0.95, weight decay
  0.05, here on every parameter, not only matrices as ``engine.optim.build_optimizer`` does),
  warm-up times cosine and clipping at 1.0, with either the policy's flow-matching loss
  (``mot.world_action_loss``, no future tokens) or plain regression of the velocity at t = 1;
* reference (``transformer``, not the paper's model): a plain pre-LN ``nn.TransformerEncoder``
  of the same width, depth and heads over [Proj(LN(z)) + learnt places; Linear(text);
  H learnt query tokens], regressing the chunk from the query tokens: is the task hard for
  the MoT only, or for any transformer of this size?
* metric: the median distance between the predicted and true (x, y) in [-1, 1] units on 256
  fixed held-out scenes (cached sampling for the flow loss), against the mean-position baseline.

``python -m experiments.binding_check --scale small --steps 4000 --out runs/mot_binding``
``... --runs regression:one,transformer:one --objects 1 --set depth=2 --seed 1``
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys

import torch
from torch import nn

from leapbot_lite.config import check, get_scale, seed_everything
from leapbot_lite.io import atomic_write_bytes, atomic_write_json
from leapbot_lite.mot.cache import sample_actions
from leapbot_lite.mot.config import MoTConfig
from leapbot_lite.mot.flow import world_action_loss
from leapbot_lite.mot.model import WorldActionMoT, patchify
from leapbot_lite.mot.text import OfflineTextEncoder
from leapbot_lite.progress import progress

NAMES = ("apple", "orange", "banana", "starfruit")
LOSSES = ("flow", "regression", "transformer")  # the last: the plain-transformer reference
SCALE = 1.7  # target units: a uniform column index in [-1, 1] has variance ~0.4


class BindingScenes:
    """Seeded synthetic scenes for ``cfg``; ``sample(n, generator)`` -> dict (module docstring)."""

    def __init__(self, cfg: MoTConfig, n_objects: int = 4, named: bool = True, seed: int = 0):
        t, h, w = cfg.grid
        check(1 <= n_objects <= min(len(NAMES), h * w), "n_objects",
              f"in [1, {min(len(NAMES), h * w)}]", n_objects)
        self.cfg, self.n_objects, self.named = cfg, n_objects, named
        g = torch.Generator().manual_seed(seed)
        self.codes = 2.0 * torch.randn(n_objects, cfg.d_z, generator=g)
        text = OfflineTextEncoder(cfg.text_dim, cfg.text_len)(
            [f"put the {NAMES[i]} in the basket" for i in range(n_objects)])
        self.text, self.text_mask = text["text"], text["text_mask"]

    def sample(self, n: int, generator: torch.Generator) -> dict:
        c = self.cfg
        t, h, w = c.grid
        z = torch.randn(n, c.n_views, t, h, w, c.d_z, generator=generator)
        cells = torch.stack([torch.randperm(h * w, generator=generator)[: self.n_objects]
                             for _ in range(n)])                          # (n, objects)
        name = torch.randint(self.n_objects, (n,), generator=generator)
        rows = torch.arange(n)
        for j in range(self.n_objects):
            keep = torch.ones(n, dtype=torch.bool) if self.named else name == j
            y, x = cells[keep, j] // w, cells[keep, j] % w
            z[rows[keep], 0, 0, y, x] += self.codes[j]
        cell = cells[rows, name]
        xy = torch.stack([cell % w, cell // w], 1).float() / torch.tensor([w - 1, h - 1]) * 2 - 1
        actions = torch.zeros(n, c.horizon, c.action_dim)
        actions[:, :, :2] = SCALE * xy[:, None]
        context = {"text": self.text[name], "text_mask": self.text_mask[name],
                   "proprio": torch.zeros(n, c.proprio_dim)}
        return {"z": z, "name": name, "xy": xy, "actions": actions, "context": context}


class PlainTransformer(nn.Module):
    """The reference model (module docstring): z (b, V, t, h, w, d_z) + context -> (b, H, A)."""

    def __init__(self, cfg: MoTConfig, pos_std: float = 0.02):
        super().__init__()
        d = cfg.d_model
        self.cfg = cfg
        self.norm_z = nn.LayerNorm(cfg.d_z)
        self.proj = nn.Linear(cfg.token_dim, d)
        self.text_proj = nn.Linear(cfg.text_dim, d)
        self.places = nn.Parameter(pos_std * torch.randn(cfg.n_anchor, d))
        self.queries = nn.Parameter(0.02 * torch.randn(cfg.horizon, d))
        layer = nn.TransformerEncoderLayer(d, cfg.heads, round(cfg.mlp_ratio * d), dropout=0.0,
                                           batch_first=True, norm_first=True)
        self.encoder = nn.TransformerEncoder(layer, cfg.depth, enable_nested_tensor=False)
        self.readout = nn.Linear(d, cfg.action_dim)

    def forward(self, z: torch.Tensor, context: dict) -> torch.Tensor:
        b, H = z.shape[0], self.cfg.horizon
        x = torch.cat([self.proj(patchify(self.norm_z(z), self.cfg.patch)) + self.places,
                       self.text_proj(context["text"]), self.queries.expand(b, -1, -1)], 1)
        valid = torch.cat([torch.ones(b, self.cfg.n_anchor, dtype=torch.bool),
                           context["text_mask"], torch.ones(b, H, dtype=torch.bool)], 1)
        return self.readout(self.encoder(x, src_key_padding_mask=~valid)[:, -H:])


def velocity_at_one(model: WorldActionMoT, batch: dict) -> torch.Tensor:
    """u^a (b, H, A) at t = 1 with a zero noisy chunk: the regression run's output (-a)."""
    b, c = batch["z"].shape[0], model.cfg
    zeros = torch.zeros(b, c.horizon, c.action_dim)
    return model(batch["z"], None, zeros, None, torch.ones(b), batch["context"])["v_a"]


def predict_xy(model: WorldActionMoT, batch: dict, loss: str, seed: int = 0) -> torch.Tensor:
    """(b, 2) predicted (x, y): the mean over the chunk of its first two dimensions / SCALE."""
    with torch.no_grad():
        if loss == "transformer":
            a = model(batch["z"], batch["context"])
        elif loss == "flow":
            a = sample_actions(model, batch["z"], batch["context"],
                               generator=torch.Generator().manual_seed(seed))
        else:
            a = -velocity_at_one(model, batch)
    return a[:, :, :2].mean(1) / SCALE


def probe_optimizer(model: nn.Module, lr: float, steps: int):
    """AdamW (betas 0.9 / 0.95, weight decay 0.05 on every parameter) and a warm-up (50 steps
    or a tenth) times cosine schedule over ``steps`` -> ``(optimizer, scheduler)``."""
    opt = torch.optim.AdamW(model.parameters(), lr, betas=(0.9, 0.95), weight_decay=0.05)
    warmup = max(1, min(50, steps // 10))
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: min(1.0, (s + 1) / warmup) * 0.5 * (
        1 + math.cos(math.pi * min(s, steps) / steps)))
    return opt, sched


def optimizer_step(model: nn.Module, opt, sched, loss: torch.Tensor) -> None:
    """Backward ``loss``, clip the gradient norm at 1.0, step the optimizer and the schedule."""
    opt.zero_grad()
    loss.backward()
    torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
    opt.step()
    sched.step()


def binding_check(scale: str = "small", steps: int = 4000, loss: str = "flow", named: bool = True,
                  n_objects: int = 4, lr: float = 1e-3, batch_size: int = 32, evals: int = 5,
                  seed: int = 0, show: bool = True, **mot_fields) -> dict:
    """Train a fresh ``WorldActionMoT`` (the ``scale`` preset, ``mot_fields`` replaced) on the
    synthetic task; the held-out error at ``evals`` evenly spaced steps (module docstring)."""
    check(loss in LOSSES, "loss", f"one of {LOSSES}", loss)
    check(isinstance(steps, int) and steps >= 1, "steps", "an int >= 1", steps)
    check(isinstance(evals, int) and 1 <= evals <= steps, "evals", f"an int in [1, {steps}]", evals)
    cfg = dataclasses.replace(MoTConfig.preset(get_scale(scale)), **mot_fields)
    seed_everything(seed)
    scenes = BindingScenes(cfg, n_objects, named, seed)
    test = scenes.sample(256, torch.Generator().manual_seed(seed + 999))
    base = float((test["xy"] - test["xy"].mean(0)).norm(dim=1).median())
    model = PlainTransformer(cfg) if loss == "transformer" else WorldActionMoT(cfg)
    opt, sched = probe_optimizer(model, lr, steps)
    g, g_loss = torch.Generator().manual_seed(seed + 1), torch.Generator().manual_seed(seed + 2)
    at = {round(steps * (i + 1) / evals) for i in range(evals)}
    log = []
    for step in progress(range(1, steps + 1), desc=f"binding check ({loss})", enable=show):
        b = scenes.sample(batch_size, g)
        if loss == "flow":
            total, _ = world_action_loss(model, b["z"], None, b["actions"], b["context"],
                                         lambda_a=1.0, lambda_s=0.0, lambda_f=0.0,
                                         generator=g_loss)
        elif loss == "transformer":
            total = (model(b["z"], b["context"]) - b["actions"]).pow(2).mean()
        else:
            total = (velocity_at_one(model, b) + b["actions"]).pow(2).mean()  # target -a
        optimizer_step(model, opt, sched, total)
        if step in at:
            model.eval()
            err = float((predict_xy(model, test, loss, seed) - test["xy"]).norm(dim=1).median())
            model.train()
            log.append({"step": step, "loss": round(float(total.detach()), 4),
                        "heldout_error": round(err, 4)})
    return {"scale": scale, "steps": steps, "loss": loss, "named": named, "n_objects": n_objects,
            "lr": lr, "batch_size": batch_size, "seed": seed, "mot_fields": mot_fields,
            "mean_baseline": round(base, 4), "log": log}


def write_report(results: list[dict], out: str, command: str) -> None:
    """``out.json`` and ``out.md``: one table row per evaluation step of each run."""
    lines = ["# Can the MoT learn to find a named object? (synthetic, unlimited scenes)", "",
             f"Command: `{command}`", "",
             "Held-out median (x, y) error in [-1, 1] units; predicting the mean position scores "
             "the baseline. Module docstring: `experiments/binding_check.py`.", "",
             "| run | step | train loss | held-out error | mean baseline |",
             "|---|---|---|---|---|"]
    for r in results:
        kind = (f"named of {r['n_objects']}" if r["named"] else
                "one object" + ("" if r["n_objects"] == 4 else f", {r['n_objects']} codes"))
        name = (f"{r['loss']}, {kind}"
                + "".join(f", {k}={v}" for k, v in r["mot_fields"].items()))
        for e in r["log"]:
            lines.append(f"| {name} | {e['step']} | {e['loss']} | {e['heldout_error']} | "
                         f"{r['mean_baseline']} |")
    atomic_write_json(out + ".json", {"command": command, "runs": results})
    atomic_write_bytes(out + ".md", ("\n".join(lines) + "\n").encode())


def mot_overrides(sets: list[str], scale: str) -> dict:
    """``["depth=2", ...]`` -> MoTConfig fields, parsed as ``leapbot train --set`` does."""
    from leapbot_lite.config import apply_overrides, parse_assignments

    given = parse_assignments(sets)
    cfg = apply_overrides(MoTConfig.preset(scale), given, "--set ")
    return {k: getattr(cfg, k) for k in given}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scale", default=None)
    ap.add_argument("--steps", type=int, default=4000)
    ap.add_argument("--runs", default="flow:named,regression:one",
                    help="comma list of LOSS:named|one (named of N objects, or one object); "
                         "LOSS: flow | regression (the MoT) | transformer (plain reference)")
    ap.add_argument("--objects", type=int, default=4, help="object codes N")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="FIELD=VALUE",
                    help="override a MoTConfig field (e.g. depth=2); repeatable")
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--evals", type=int, default=5, help="evaluations per run")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True, help="report path without suffix")
    args = ap.parse_args(argv)
    fields = mot_overrides(args.sets, get_scale(args.scale))
    runs = []
    for spec in args.runs.split(","):
        loss, _, kind = spec.partition(":")
        check(kind in ("named", "one"), "--runs", "LOSS:named or LOSS:one", spec)
        runs.append(binding_check(get_scale(args.scale), args.steps, loss, named=kind == "named",
                                  n_objects=args.objects, lr=args.lr,
                                  evals=min(args.evals, args.steps), seed=args.seed, **fields))
        print(json.dumps(runs[-1]["log"][-1] | {"run": spec}), file=sys.stderr)
    command = "python -m experiments.binding_check " + " ".join(argv or sys.argv[1:])
    write_report(runs, args.out, command)
    print(json.dumps({"out": args.out, "runs": [{"run": s, **r["log"][-1]} for s, r in
                                                 zip(args.runs.split(","), runs)]}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
