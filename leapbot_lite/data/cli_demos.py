"""``leapbot demos``: generate expert demonstrations (resumable; see leapbot_lite.data.demos).

    leapbot demos --scale toy --episodes 20 --seed 0 --out DIR [--perturb lighting=0.5 ...] --json

Without ``--out`` the episodes go to the pipeline's artifact directory of stage ``demos`` (the
same one ``ensure("demos")`` uses), so later stages reuse them. With ``--json`` the last stdout
line is the summary as JSON (``episodes``, ``success_rate``, ``frames``, ``frames_per_s``,
``out``, ...); the progress bar and logs go to stderr.

``--out DIR`` is locked (the pipeline's stage lock beside it): a second run on the same
directory is refused at once. A fresh ``DIR`` must be empty or an episode dataset (its settings
are then checked); a directory holding other files is refused unless ``--force`` (the episodes
are then written beside those files, which are left as they are). Every option is checked
before anything is written; a refusal is one line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
from pathlib import Path

from leapbot_lite.config import SCALES, ConfigError, get_scale


def _assignment(text: str, what: str) -> tuple[str, str]:
    if "=" not in text:
        raise ConfigError(f"{what}: expected NAME=VALUE, got {text!r}")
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


def _same_kind(value, default) -> bool:
    """Whether an override ``value`` has the type of the field's ``default`` (a list for a
    tuple, of items of the default's item type; a float field takes an int)."""
    if isinstance(default, bool) or isinstance(value, bool):
        return type(value) is type(default)
    if isinstance(default, float):
        return isinstance(value, (int, float))
    if isinstance(default, tuple):
        kinds = {type(x) for x in default} or {str}
        return isinstance(value, list) and all(type(x) in kinds for x in value)
    return type(value) is type(default)


def parse_world(items: list[str]) -> dict:
    """``["image_size=32"]`` -> ``{"image_size": 32}`` (values parsed as JSON, else strings),
    each a ``sim.WorldConfig`` field given a value of that field's type."""
    import dataclasses

    pairs = [_assignment(item, "--set") for item in items]  # the syntax first: no sim import
    if not pairs:
        return {}
    from leapbot_lite.sim import WorldConfig

    defaults = {f.name: getattr(WorldConfig(), f.name) for f in dataclasses.fields(WorldConfig)}
    out = {}
    for key, value in pairs:
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
        if key not in defaults:
            raise ConfigError(f"--set {key}: expected a WorldConfig field {sorted(defaults)}, "
                              f"got {key!r}")
        default = defaults[key]
        if not _same_kind(out[key], default):
            kind = "a list" if isinstance(default, tuple) else type(default).__name__
            raise ConfigError(f"--set {key}: expected {kind} like {json.dumps(default)}, "
                              f"got {value!r}")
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
    p.add_argument(
        "--force",
        action="store_true",
        help="write into an --out directory that holds other files (they are left as they are)",
    )
    p.add_argument("--json", action="store_true", help="end with one JSON line on stdout")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from leapbot_lite.data.demos import check_out_dir, generate_demos
    from leapbot_lite.data.stages import config, default_workers

    # every option is checked before anything is logged or written (a refusal is one line)
    scale = get_scale(args.scale)
    overrides = {
        "seed": args.seed,
        "perturb": parse_perturb(args.perturb),
        "world": parse_world(args.world),
    }
    if args.episodes is not None:
        overrides["episodes"] = args.episodes
    cfg = config(scale, **overrides)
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
        out = ensure("demos", scale, {"demos": overrides}, progress=progress)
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
