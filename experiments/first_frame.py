"""Does the object head place the named fruit from the scene, or look the episode up?

On the step-0 window of each training and held-out episode of a policy's own latent dataset,
the object head at flow time t = 1 (``policy.objects.fruit_xy_at_t1``: pure-noise actions and
future latents) is read four ways:

* ``own``: the episode's own scene, instruction and proprio;
* ``donor proprio``: the proprio of a donor episode (the previous one in the list);
* ``donor scene``: the donor's scene latents, the episode's own instruction and proprio;
* ``median proprio``: the median start proprio of the episodes read.

Each readout's median named-fruit xy error is measured against three positions: the episode's
own named fruit (``own``), the donor's named fruit (``donor``), and where the fruit that the
episode's instruction names lies in the donor's scene (``named``). Given the donor's scene, a
head that reads the scene and the instruction lands on ``named``; one that recognises a
training scene and recalls its answer, whatever the instruction, lands on ``donor``; one that
recognises a training episode by its start pose (a varied start makes it unique) follows the
donor's proprio. Writes ``OUT.json`` and ``OUT.md``. Command::

    python -m experiments.first_frame --checkpoint artifacts/small/POLICY --episodes 200 --out runs/first_frame/NAME
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

from leapbot_lite.config import ConfigError, check
from leapbot_lite.io import atomic_write_bytes, atomic_write_json

READOUTS = ("own", "donor proprio", "donor scene", "median proprio")


def step0_batch(model, split: str, episodes: int) -> dict:
    """The step-0 windows of the first ``episodes`` episodes of the policy's ``split``
    (``"train"`` or ``"heldout"``) as one batch, objects attached."""
    from leapbot_lite.policy.latents import LatentDataset

    rec = model.record
    eps = rec["split"][split][:episodes]
    ds = LatentDataset(rec["latents"]["path"], episodes=eps).attach_objects()
    idx = torch.nonzero(ds.w["step"] == 0).flatten()
    check(len(idx) >= 2, f"{split} episodes", "at least two with a step-0 window", len(idx))
    items = [ds[int(i)] for i in idx]
    batch = {k: torch.stack([it[k] for it in items]) for k in items[0]}
    batch["instruction_id"] = ds.w["instruction_id"][idx]
    return batch


def swap_errors(model, batch: dict, seed: int = 0) -> dict:
    """``{readout: {"own": m, "donor": m, "named": m}}`` median named-fruit errors (m) of each
    of :data:`READOUTS` (module doc), ``windows`` and ``fruit_distance`` (own fruit to the
    donor's, median)."""
    from leapbot_lite.policy.objects import fruit_xy_at_t1, object_positions

    xy = batch["obj_xy"][:, :2].float()
    donor = torch.roll(torch.arange(len(xy)), 1)
    lat = model.record["latents"]
    named = object_positions(lat["sources"]["demos"]["path"], batch["episode"][donor],
                             torch.zeros(len(xy), dtype=torch.long), batch["instruction_id"],
                             lat["instructions"])[:, :2]
    median = batch["proprio"].median(0).values.expand_as(batch["proprio"])
    inputs = {"own": (batch["z_obs"], batch["proprio"]),
              "donor proprio": (batch["z_obs"], batch["proprio"][donor]),
              "donor scene": (batch["z_obs"][donor], batch["proprio"]),
              "median proprio": (batch["z_obs"], median)}
    out: dict = {}
    for name in READOUTS:
        z, proprio = inputs[name]
        ctx = model.batch_context({**batch, "proprio": proprio})
        pred = fruit_xy_at_t1(model, z, ctx, torch.Generator().manual_seed(seed))
        out[name] = {k: float((pred - t).norm(dim=1).median())
                     for k, t in (("own", xy), ("donor", xy[donor]), ("named", named))}
    out["windows"] = len(xy)
    out["fruit_distance"] = float((xy - xy[donor]).norm(dim=1).median())
    return out


def table(rows: dict, checkpoint: str) -> str:
    lines = [f"Object head at t = 1 on step-0 windows, policy `{Path(checkpoint).name}` "
             "(median named-fruit xy error to the episode's own fruit / the donor's / the own-named "
             "fruit in the donor's scene):", "",
             "| episodes | windows | " + " | ".join(READOUTS) + " | own-donor fruit distance |",
             "|---|---|" + "---|" * (len(READOUTS) + 1)]
    for split, r in rows.items():
        cells = [" / ".join(f"{100 * r[n][k]:.1f}" for k in ("own", "donor", "named")) + " cm"
                 for n in READOUTS]
        lines.append(f"| {split} | {r['windows']} | " + " | ".join(cells)
                     + f" | {100 * r['fruit_distance']:.1f} cm |")
    return "\n".join(lines) + "\n"


def trained_policy(checkpoint: str):
    """The policy artifact ``checkpoint`` loaded in eval mode; a ConfigError naming
    ``--checkpoint`` if it is not one."""
    from leapbot_lite.policy.stages import load_policy

    check(Path(checkpoint, "model.safetensors").is_file(), "--checkpoint",
          "a policy artifact directory", checkpoint)
    model = load_policy(checkpoint)
    model.eval()
    return model


def write_report(out: str | Path, rec: dict, md: str) -> None:
    """``rec`` as ``OUT.json`` and ``md`` as ``OUT.md`` (atomic writes); ``md`` is printed."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out.with_suffix(".json"), rec)
    atomic_write_bytes(out.with_suffix(".md"), md.encode())
    print(md, end="")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.first_frame", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", required=True, help="policy artifact directory")
    p.add_argument("--episodes", type=int, default=200, help="per split (at most)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="runs/first_frame",
                   help="report path without suffix (writes OUT.json and OUT.md)")
    args = p.parse_args(argv)
    try:
        check(args.episodes >= 2, "--episodes", "an int >= 2", args.episodes)
        model = trained_policy(args.checkpoint)
        check(model.obj_head is not None, "--checkpoint", "a policy trained with lambda_obj > 0",
              args.checkpoint)
        rows = {s: swap_errors(model, step0_batch(model, s, args.episodes), args.seed)
                for s in ("train", "heldout")}
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    write_report(args.out, {"checkpoint": args.checkpoint, "rows": rows},
                 table(rows, args.checkpoint))
    return 0


if __name__ == "__main__":
    sys.exit(main())
