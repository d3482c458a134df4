"""Which part of the layout perturbation does a policy fail on?

The ``layout`` axis at severity s (``sim.layout.sample_layout``) changes three things at once:
where the containers stand (jitter +-(2 + 5 s) cm, wider yaw), where the fruits lie (slot
jitter +-(2 + 10 s) cm in a wider region, wider yaw) and ``round(3 s)`` distractors on the table.
This probe rolls a policy out with one part at a time, taken from the layout the axis draws at
``--severity`` and the rest from the episode's clean layout:

* ``all``: the axis itself (the same scenes as ``leapbot eval --perturb layout=S``);
* ``containers``: the perturbed containers, the clean fruits, no distractors;
* ``fruits``: the clean containers, the perturbed fruits, no distractors;
* ``fruit_xy`` / ``fruit_yaw``: the fruits' perturbed positions with their clean yaws, or the
  reverse, the containers clean, no distractors;
* ``distractors``: the clean layout plus the perturbed layout's distractors; one that would
  overlap a clean object is redrawn in the perturbed placement region (up to 200 tries, else
  it stays parked).

Episodes run in this process (the patched layout function does not reach spawned workers).
``--object-head`` also asks whether the policy's representation holds where the moved fruit
is: on each scene's first observation of the ``fruit_xy`` part it reads the object head
(``policy.objects``, trained with ``lambda_obj > 0``) from the joint forward with pure-noise
actions and future latents (t = 1), and gives the median error of its named-fruit xy by the
fruit's distance from its slot (and on the clean scenes, for reference).
Writes ``OUT.json`` and ``OUT.md``. Command::

    python -m experiments.layout_parts --pretrained small --episodes 50 --object-head --out runs/layout_parts
"""

from __future__ import annotations

import argparse
import copy
import sys
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import torch

from leapbot_lite.config import ConfigError, check
from leapbot_lite.io import atomic_write_bytes, atomic_write_json

PARTS = ("all", "containers", "fruits", "fruit_xy", "fruit_yaw", "distractors")
# the named fruit's distance from the nearest slot (as slot_offsets measures it), in m
OFFSET_BINS = (("<= 2 cm", 0.0, 0.0201), ("2-4 cm", 0.0201, 0.04), (">= 4 cm", 0.04, np.inf))


def offset_bin(d: float) -> str:
    """The name of the :data:`OFFSET_BINS` bin holding the distance ``d`` (m)."""
    return next(n for n, lo, hi in OFFSET_BINS if lo <= d < hi)


def _overlaps(xy, radius, placed) -> bool:
    from leapbot_lite.sim.layout import GAP

    return any(np.hypot(xy[0] - px, xy[1] - py) <= radius + pr + GAP for px, py, pr in placed)


def combine(part: str, clean: dict, perturbed: dict, fruits, containers,
            severity: float = 0.5, rng: np.random.Generator | None = None) -> dict:
    """The layout of ``part`` from a ``clean`` and a ``perturbed`` draw of ``sample_layout``
    (``{"containers": {name: (x, y, yaw)}, "free": {name: (x, y, z, yaw)}}``); ``rng`` redraws
    the distractors that overlap a clean object, in the placement region of ``severity``."""
    from leapbot_lite.sim import props
    from leapbot_lite.sim.layout import FRUIT_REGION, FRUIT_REGION_WIDE

    check(part in PARTS, "part", f"one of {PARTS}", part)
    if part == "all":
        return perturbed
    cont_src = perturbed if part == "containers" else clean
    fruit_src = perturbed if part == "fruits" else clean
    out = {"containers": {c: cont_src["containers"][c] for c in containers},
           "free": {f: fruit_src["free"][f] for f in fruits}}
    if part in ("fruit_xy", "fruit_yaw"):
        xy_src, yaw_src = (perturbed, clean) if part == "fruit_xy" else (clean, perturbed)
        out["free"] = {f: (*xy_src["free"][f][:3], yaw_src["free"][f][3]) for f in fruits}
    if part == "distractors":
        placed = [(x, y, props.CONTAINERS[c].radius) for c, (x, y, _) in out["containers"].items()]
        placed += [(x, y, props.FRUITS[f].radius) for f, (x, y, _, _) in out["free"].items()]
        rng = rng if rng is not None else np.random.default_rng(0)
        (x0, x1), (y0, y1) = FRUIT_REGION
        (wx0, wx1), (wy0, wy1) = FRUIT_REGION_WIDE
        box = [a + (b - a) * severity for a, b in ((x0, wx0), (x1, wx1), (y0, wy0), (y1, wy1))]
        for name, pose in perturbed["free"].items():
            if name not in props.DISTRACTORS:
                continue
            for _ in range(200):
                if not _overlaps(pose[:2], 0.035, placed):
                    out["free"][name] = pose
                    placed.append((pose[0], pose[1], 0.035))
                    break
                pose = (rng.uniform(box[0], box[1]), rng.uniform(box[2], box[3]), *pose[2:])
    return out


def slot_offsets(layout: dict, fruits) -> dict[str, float]:
    """Each fruit's distance (m, the larger of |dx| and |dy|, as the jitter is drawn) from the
    nearest fruit slot; training's demonstrations hold it within ``FRUIT_JITTER`` (2 cm)."""
    from leapbot_lite.sim.layout import FRUIT_SLOT_Y, FRUIT_SLOTS_X

    out = {}
    for f in fruits:
        x, y = layout["free"][f][:2]
        out[f] = min(max(abs(x - sx), abs(y - FRUIT_SLOT_Y)) for sx in FRUIT_SLOTS_X)
    return out


@contextmanager
def layout_part(part: str, offsets: list | None = None):
    """Patch the task's ``sample_layout`` so that a ``layout`` perturbation applies only
    ``part`` (a clean episode, severity 0, is left as it is); each layout's
    :func:`slot_offsets` are appended to ``offsets``."""
    from leapbot_lite.sim import task

    original = task.sample_layout

    def sample(fruits, containers, rng, severity=0.0, layout_rng=None, fruit_layout="uniform"):
        if not severity or layout_rng is None:
            out = original(fruits, containers, rng, severity, layout_rng, fruit_layout)
        else:
            clean = original(fruits, containers, copy.deepcopy(rng), 0.0, None, fruit_layout)
            perturbed = original(fruits, containers, rng, severity, layout_rng, fruit_layout)
            out = combine(part, clean, perturbed, fruits, containers, severity, layout_rng)
        if offsets is not None:
            offsets.append(slot_offsets(out, fruits))
        return out

    task.sample_layout = sample
    try:
        yield
    finally:
        task.sample_layout = original


def run(checkpoint: str, parts=PARTS, episodes: int = 50, severity: float = 0.5,
        seed: int = 0, progress: bool = True) -> list[dict]:
    """One evaluation per part (``evaluate`` in this process); rows of the table."""
    from leapbot_lite.evaluation.cli_eval import make_agent_factory
    from leapbot_lite.evaluation.evaluate import evaluate, policy_world
    from leapbot_lite.policy.objects import named_objects

    world = policy_world(checkpoint)
    factory = make_agent_factory(checkpoint)
    rows = []
    for part in parts:
        offsets: list[dict] = []
        with layout_part(part, offsets):
            res = evaluate(factory, world, episodes, seed, {"layout": severity}, workers=1,
                           progress_bar=progress, desc=part)
        check(len(offsets) == episodes, "layouts drawn", f"one per episode ({episodes})",
              len(offsets))
        bins = {name: [0, 0] for name, _, _ in OFFSET_BINS}
        for ep, off in zip(res["per_episode"], offsets):
            fruit, _ = named_objects(ep["instruction"], world.fruits, world.containers)
            name = offset_bin(off[fruit])
            bins[name][0] += int(ep["success"])
            bins[name][1] += 1
        rows.append({"part": part, "successes": res["successes"], "episodes": episodes,
                     "ci95": res["ci95"], "failure_reasons": res["failure_reasons"],
                     "by_named_fruit_offset": bins})
    return rows


@torch.no_grad()
def object_head_errors(checkpoint: str, episodes: int = 50, severity: float = 0.5,
                       seed: int = 0, part: str = "fruit_xy") -> dict:
    """The object head's named-fruit xy on the first observation of each scene of ``part``
    (severity 0: the clean scenes) against the truth: the median error (m) by the fruit's
    :func:`slot_offsets` bin, ``{bin: [median error, scenes]}``."""
    from leapbot_lite.evaluation.agent import WorldActionAgent
    from leapbot_lite.evaluation.evaluate import eval_seeds, policy_world
    from leapbot_lite.policy.encode import encode_observation
    from leapbot_lite.policy.objects import fruit_xy_at_t1, named_objects
    from leapbot_lite.sim import make_env

    agent = WorldActionAgent(checkpoint)
    model = agent.model
    check(model.obj_head is not None, "checkpoint", "a policy trained with lambda_obj > 0",
          checkpoint)
    model.eval()
    world = policy_world(checkpoint)
    env = make_env(world, perturb={"layout": severity} if severity else {})
    gen = torch.Generator().manual_seed(seed)
    errors = {name: [] for name, _, _ in OFFSET_BINS}
    offsets: list[dict] = []
    with layout_part(part, offsets):
        for s in eval_seeds(seed, episodes):
            obs = env.reset(s)
            fruit, _ = named_objects(obs["instruction"], world.fruits, world.containers)
            a = env.free_qadr[fruit]
            xy = np.asarray(env.data.qpos[a:a + 2], dtype=np.float64)
            z_obs = encode_observation(agent.fx, agent.isae, obs, obs_clip=agent.obs_clip)
            text, mask = model.embed_text([obs["instruction"]])
            ctx = model.batch_context({"text": text, "text_mask": mask,
                                       "proprio": torch.as_tensor(obs["proprio"]).float()[None]})
            pred = fruit_xy_at_t1(model, z_obs, ctx, gen)[0].double().numpy()
            errors[offset_bin(offsets[-1][fruit])].append(float(np.linalg.norm(pred - xy)))
    env.close()
    return {"part": part if severity else "clean", "episodes": episodes,
            "median_error_m": {n: [float(np.median(e)) if e else None, len(e)]
                               for n, e in errors.items()}}


def table(rows: list[dict], checkpoint: str, severity: float) -> str:
    lines = [f"Layout parts at severity {severity}, policy `{Path(checkpoint).name}`:", "",
             "| part | success | 95% Wilson | failures | "
             + " | ".join(f"named fruit {n} from its slot" for n, _, _ in OFFSET_BINS) + " |",
             "|---|---|---|---|" + "---|" * len(OFFSET_BINS)]
    for r in rows:
        lo, hi = r["ci95"]
        by = " | ".join(f"{k}/{n}" for k, n in r["by_named_fruit_offset"].values())
        lines.append(f"| {r['part']} | {r['successes']}/{r['episodes']} | "
                     f"[{100 * lo:.1f}%, {100 * hi:.1f}%] | {r['failure_reasons']} | {by} |")
    return "\n".join(lines) + "\n"


def head_table(heads: list[dict]) -> str:
    title = "Object head, named fruit's xy on each scene's first observation (median error, scenes):"
    header = " | ".join(f"named fruit {n} from its slot" for n, _, _ in OFFSET_BINS)
    lines = ["", title, "", f"| scenes | {header} |", "|---|" + "---|" * len(OFFSET_BINS)]
    for h in heads:
        cells = [f"{'-' if m is None else f'{100 * m:.1f} cm'} ({k})"
                 for m, k in h["median_error_m"].values()]
        lines.append(f"| {h['part']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.layout_parts", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", default=None, help="policy artifact directory")
    p.add_argument("--pretrained", default=None, metavar="NAME", help="pretrained/NAME instead")
    p.add_argument("--parts", default=",".join(PARTS), help=f"comma list of {PARTS}")
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--severity", type=float, default=0.5)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="runs/layout_parts")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--object-head", action="store_true",
                   help="also read the object head on the fruit_xy scenes (module doc)")
    p.add_argument("--head-only", action="store_true",
                   help="only the object head's readout (clean and fruit_xy scenes), no rollouts")
    args = p.parse_args(argv)
    try:
        from leapbot_lite.evaluation.cli_eval import resolve_pretrained

        parts = tuple(s for s in args.parts.split(",") if s)
        bad = [s for s in parts if s not in PARTS]
        check(parts and not bad, "--parts", f"a comma list of {PARTS}", args.parts)
        check(args.episodes >= 1, "--episodes", "an int >= 1", args.episodes)
        check(0 < args.severity <= 1, "--severity", "in (0, 1]", args.severity)
        resolve_pretrained(args)
        heads = ([object_head_errors(args.checkpoint, args.episodes, sev, args.seed)
                  for sev in (0.0, args.severity)] if args.object_head or args.head_only
                 else None)
        rows = [] if args.head_only else run(args.checkpoint, parts, args.episodes,
                                             args.severity, args.seed, not args.no_progress)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    md = (table(rows, args.checkpoint, args.severity) if rows else "") + \
        (head_table(heads) if heads else "")
    atomic_write_json(out.with_suffix(".json"), {"checkpoint": args.checkpoint,
                                                  "severity": args.severity, "rows": rows,
                                                  "object_head": heads})
    atomic_write_bytes(out.with_suffix(".md"), md.encode())
    print(md, end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
