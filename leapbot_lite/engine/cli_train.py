"""``leapbot train STAGE``: train one pipeline stage (prerequisites built first, cached).

    leapbot train isae --scale toy --out runs/isae [--steps N] [--resume] [--set field=value ...]
    torchrun --nproc_per_node N -m leapbot_lite.cli train policy --out runs/policy --json

``--set`` takes a dotted field path of STAGE's config (``train.lr=3e-4``), or of a
prerequisite's when it starts with a stage name (``isae.model.lambda_iso=0``: no SIGReg).
``--json`` ends with one JSON line: the stage summary plus ``stage``, ``scale`` and ``out``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import sys
from pathlib import Path
from typing import Any

from leapbot_lite.config import ConfigError, check, get_scale, parse_assignments

log = logging.getLogger(__name__)


def add_arguments(p: argparse.ArgumentParser) -> None:
    from leapbot_lite.engine.pipeline import STAGES

    p.add_argument("stage", help=f"one of {', '.join(STAGES)}")
    p.add_argument("--scale", default=None,
                   help="toy | small | paper (default: $LEAPBOT_SCALE or toy)")
    p.add_argument("--out", type=Path, default=None,
                   help="output directory (default: the cached artifact directory of the stage)")
    p.add_argument("--steps", type=int, default=None, help="override the preset's training steps")
    p.add_argument("--resume", action="store_true",
                   help="continue from the newest checkpoint in --out")
    p.add_argument("--force", action="store_true",
                   help="if --out holds something else (another stage's artifact, a dataset, "
                   "other files, or this stage built with other settings), move it aside to "
                   ".<name>.set-aside-<i> beside it and build afresh (without --force such a run "
                   "is refused, nothing changed)")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="FIELD=VALUE",
                   help="override a config field (repeatable; STAGE.FIELD for a prerequisite)")
    p.add_argument("--seed", type=int, default=None,
                   help="shorthand for --set train.seed=N (seed=N for a stage that does not train)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true", help="end with one JSON line on stdout")


def build_overrides(args: argparse.Namespace) -> dict[str, dict]:
    """``{stage: {dotted field: text}}`` from ``--set`` and ``--seed`` (coerced on resolving)."""
    from leapbot_lite.engine.pipeline import STAGES, all_deps

    stage = args.stage
    reachable = set(all_deps(stage)) | {stage}
    out: dict[str, dict[str, Any]] = {}

    def put(target: str, field: str, value: Any, source: str) -> None:
        check(target in reachable, source,
              f"an option for {stage} or its prerequisites {sorted(reachable - {stage})}",
              f"{target}.{field}")
        fields = out.setdefault(target, {})
        check(field not in fields, f"{target}.{field}", "given once", f"again by {source}")
        fields[field] = value

    for key, text in parse_assignments(args.sets).items():
        head, _, rest = key.partition(".")
        target, field = (head, rest) if rest and head in STAGES else (stage, key)
        put(target, field, text, "--set")
    if args.seed is not None:
        put(stage, "train.seed" if STAGES[stage].trains else "seed", args.seed, "--seed")
    return out


def run(args: argparse.Namespace) -> int:
    from leapbot_lite.config import artifacts_root, config_to_dict
    from leapbot_lite.engine import distributed as D
    from leapbot_lite.engine.pipeline import (
        STAGES,
        check_target,
        ensure,
        resolve,
        run_stage,
        stage_key,
        stage_lock,
    )

    logging.basicConfig(level=logging.INFO, stream=sys.stderr,
                        format="%(levelname)s %(name)s: %(message)s")
    check(args.stage in STAGES, "stage", f"one of {list(STAGES)}", args.stage)
    check(args.steps is None or args.steps >= 1, "--steps", "an int >= 1", args.steps)
    scale = get_scale(args.scale)
    configs = resolve(args.stage, scale, build_overrides(args))  # the one resolution
    if args.out is None:
        check(args.steps is None, "--out",
              "a directory when --steps is given (the cache holds presets only)", None)
        out = artifacts_root() / scale / stage_key(args.stage, scale, configs=configs)
    else:
        out = args.out.expanduser().resolve()
    progress = not args.no_progress

    info = D.init_distributed()  # no-op without torchrun
    if not info.is_main:  # rank-0-only logging: other ranks report warnings and errors only
        logging.getLogger().setLevel(logging.WARNING)
    deps: dict[str, Path] = {}
    if info.is_main:
        with D.local_only():  # prerequisites are built by rank 0 alone, cached for every rank
            deps = {d: ensure(d, scale, progress=progress, configs=configs)
                    for d in STAGES[args.stage].deps}
    deps = D.broadcast_object(deps, info)
    with contextlib.ExitStack() as stack:
        # one `leapbot train` per output directory; every rank learns whether rank 0 got it
        error = None
        if info.is_main:
            try:
                stack.enter_context(stage_lock(out, wait=False))
                if not args.force:  # refused before any rank writes (run_stage checks again)
                    error = check_target(args.stage, scale, out, steps=args.steps,
                                         resume=args.resume, cfg=configs[args.stage])
            except ConfigError as e:
                error = str(e)
        error = D.broadcast_object(error, info)
        if error is not None:
            raise ConfigError(error)
        summary = run_stage(args.stage, scale, out, deps, steps=args.steps, resume=args.resume,
                            progress=progress, force=args.force, cfg=configs[args.stage])
    for key in ("steps", "final_loss") if STAGES[args.stage].trains else ():
        if key not in summary:
            raise ConfigError(f"stage {args.stage}: summary: expected a {key!r} entry, "
                              f"got {sorted(summary)}")
    if args.json and info.is_main:
        record = {"stage": args.stage, "scale": scale, "out": str(out), **config_to_dict(summary)}
        print(json.dumps(record, default=str), flush=True)
    # Leave the process group once every rank is done (exiting with it alive can abort a gloo
    # rank at teardown); only on success: tearing down mid-collective can hang.
    D.barrier(info)
    D.shutdown(info)
    return 0
