"""``leapbot demos``: generate expert demonstrations (resumable; see leapbot_lite.data.demos).

    leapbot demos --scale toy --episodes 20 --seed 0 --out DIR [--perturb lighting=0.5 ...] --json

Without ``--out`` the episodes go to the pipeline's artifact directory of stage ``demos``, so
later stages reuse them. With ``--json`` the last stdout line is the summary as JSON.
``--out DIR`` is locked (a second run on it is refused at once) and must be empty or an episode
dataset, unless ``--force``. Every option is checked before anything is written; a refusal is
one line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
from pathlib import Path

from leapbot_lite.config import SCALES, ConfigError, apply_overrides, get_scale, parse_assignments


def world_overrides(items: list[str], scale: str) -> dict:
    """``["image_size=32"]`` -> ``{"image_size": 32}``: ``sim.WorldConfig`` fields, each value
    coerced to its field's type by :func:`leapbot_lite.config.apply_overrides`."""
    sets = parse_assignments(items, "--set")  # the syntax first: no sim import
    if not sets:
        return {}
    from leapbot_lite.sim import WorldConfig

    world = apply_overrides(WorldConfig.preset(scale), sets, "--set ")
    return {k: getattr(world, k) for k in sets}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--scale", choices=SCALES, default=None, help="preset scale (default $LEAPBOT_SCALE or toy)"
    )
    p.add_argument(
        "--episodes", type=int, default=None, help="episodes to generate (default: the preset's)"
    )
    p.add_argument(
        "--seed", type=int, default=0, help="first episode seed (episode i uses seed + i)"
    )
    p.add_argument(
        "--out", type=Path, default=None, help="output directory (default: the pipeline artifact)"
    )
    p.add_argument(
        "--perturb",
        nargs="*",
        default=[],
        metavar="AXIS=LEVEL",
        help="perturbation severities in [0, 1] applied to every episode",
    )
    p.add_argument(
        "--set",
        dest="world",
        nargs="*",
        default=[],
        metavar="FIELD=VALUE",
        help="sim.WorldConfig fields, e.g. image_size=32 (coerced to the field's type)",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        help="rollout processes (default $LEAPBOT_DEMO_WORKERS or min(2, cpus); same bytes)",
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="write into an --out directory that holds other files (they are left as they are)",
    )
    p.add_argument("--json", action="store_true", help="end with one JSON line on stdout")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from leapbot_lite.data.demos import check_out_dir, generate_demos
    from leapbot_lite.data.stages import default_workers
    from leapbot_lite.engine.pipeline import resolve
    from leapbot_lite.sim.perturbations import parse_perturb

    # every option is checked before anything is logged or written (a refusal is one line)
    scale = get_scale(args.scale)
    overrides = {
        "seed": args.seed,
        "perturb": parse_perturb(args.perturb),  # the same parser as leapbot eval's
        "world": world_overrides(args.world, scale),
    }
    if args.episodes is not None:
        overrides["episodes"] = args.episodes
    configs = resolve("demos", scale, {"demos": overrides})  # the one resolution
    cfg = configs["demos"]
    if args.workers is not None and args.workers < 1:
        raise ConfigError(f"--workers: expected an int >= 1, got {args.workers}")
    if args.force and args.out is None:
        raise ConfigError("--force: expected together with --out DIR, got no --out")
    world = cfg.world_config()
    if args.out is not None:
        check_out_dir(args.out, foreign_ok=args.force)  # refused before the lock file exists
    logging.basicConfig(
        level=logging.INFO if not args.json else logging.WARNING,
        format="%(levelname)s %(name)s: %(message)s",
    )
    progress = not args.no_progress
    if args.workers is not None:
        os.environ["LEAPBOT_DEMO_WORKERS"] = str(args.workers)  # read by the stage's build
    if args.out is None:
        from leapbot_lite.engine.pipeline import ensure

        # the pipeline's own cache entry: locked, resumed, a foreign directory set aside
        out = ensure("demos", scale, progress=progress, configs=configs)
        summary = json.loads((out / "done.json").read_text())["summary"]
    else:
        from leapbot_lite.engine.pipeline import stage_lock

        # one writer per directory: a second run is refused at once rather than left waiting
        with stage_lock(args.out, wait=False):
            summary = generate_demos(
                args.out,
                world,
                episodes=cfg.episodes,
                seed=cfg.seed,
                perturb=cfg.perturb or None,
                progress=progress,
                workers=default_workers(),
                action_noise=cfg.action_noise,
                foreign_ok=args.force,
            )
    summary = {"scale": scale, **summary}
    if args.json:
        print(json.dumps(summary, sort_keys=True))
    else:
        fps = summary["frames_per_s"]
        print(
            f"{summary['episodes']} episodes in {summary['out']}: success rate "
            f"{summary['success_rate']:.2f} ({summary['successes']}/{summary['episodes']}), "
            f"{summary['frames']} frames, {fps if fps is not None else '-'} frames/s, "
            f"{summary['generated']} generated / {summary['skipped']} resumed"
        )
        if summary["failure_reasons"]:
            print(
                "failures:", ", ".join(f"{k}: {v}" for k, v in summary["failure_reasons"].items())
            )
    return 0
