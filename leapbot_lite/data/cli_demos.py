"""``leapbot demos``: generate expert demonstrations (resumable; see leapbot_lite.data.demos).

    leapbot demos --scale toy --episodes 20 --seed 0 --out DIR [--perturb lighting=0.5 ...] --json

Without ``--out`` the episodes go to the pipeline's artifact directory of stage ``demos`` (the
same one ``ensure("demos")`` uses), so later stages reuse them. With ``--json`` the last stdout
line is the summary as JSON (``episodes``, ``success_rate``, ``frames``, ``frames_per_s``,
``out``, ...); the progress bar and logs go to stderr.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
from pathlib import Path

from leapbot_lite.config import SCALES, ConfigError, artifacts_root, get_scale


def _assignment(text: str, what: str) -> tuple[str, str]:
    if "=" not in text:
        raise argparse.ArgumentTypeError(f"{what}: expected NAME=VALUE, got {text!r}")
    k, v = text.split("=", 1)
    return k.strip(), v.strip()


def parse_perturb(items: list[str]) -> dict[str, float]:
    """``["lighting=0.5", "camera=1"]`` -> ``{"lighting": 0.5, "camera": 1.0}`` (checked)."""
    from leapbot_lite.sim import PERTURBATION_AXES

    out = {}
    for item in items:
        axis, level = _assignment(item, "--perturb")
        if axis not in PERTURBATION_AXES:
            raise ConfigError(
                f"--perturb: expected an axis in {list(PERTURBATION_AXES)}, got {axis!r}"
            )
        try:
            value = float(level)
        except ValueError:
            raise ConfigError(
                f"--perturb {axis}: expected a severity in [0, 1], got {level!r}"
            ) from None
        if not 0.0 <= value <= 1.0:
            raise ConfigError(f"--perturb {axis}: expected a severity in [0, 1], got {value}")
        out[axis] = value
    return out


def parse_world(items: list[str]) -> dict:
    """``["image_size=32"]`` -> ``{"image_size": 32}`` (values parsed as JSON, else strings)."""
    out = {}
    for item in items:
        key, value = _assignment(item, "--set")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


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
        help="WorldConfig overrides, e.g. image_size=32",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        help="rollout processes (default $LEAPBOT_DEMO_WORKERS or min(2, cpus); same bytes)",
    )
    p.add_argument("--json", action="store_true", help="end with one JSON line on stdout")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from leapbot_lite.data.demos import generate_demos
    from leapbot_lite.data.stages import config, default_workers

    logging.basicConfig(
        level=logging.INFO if not args.json else logging.WARNING,
        format="%(levelname)s %(name)s: %(message)s",
    )
    scale = get_scale(args.scale)
    overrides = {
        "seed": args.seed,
        "perturb": parse_perturb(args.perturb),
        "world": parse_world(args.world),
    }
    if args.episodes is not None:
        overrides["episodes"] = args.episodes
    cfg = config(scale, **overrides)
    progress = not args.no_progress
    if args.workers is not None:
        if args.workers < 1:
            raise ConfigError(f"--workers: expected an int >= 1, got {args.workers}")
        os.environ["LEAPBOT_DEMO_WORKERS"] = str(args.workers)  # read by the stage's build
    if args.out is None:
        from leapbot_lite.engine.pipeline import run_stage, stage_key, stage_lock

        out = artifacts_root() / scale / stage_key("demos", scale, {"demos": overrides})
        with stage_lock(out):  # never race a notebook's ensure("demos") on the same directory
            summary = run_stage("demos", scale, out, {}, overrides, progress=progress)
    else:
        summary = generate_demos(
            args.out,
            cfg.world_config(),
            episodes=cfg.episodes,
            seed=cfg.seed,
            perturb=cfg.perturb or None,
            progress=progress,
            workers=default_workers(),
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
