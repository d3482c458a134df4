"""``leapbot train STAGE``: train one pipeline stage (prerequisites built first, cached).

    leapbot train isae --scale toy --out runs/isae [--steps N] [--resume] [--set field=value ...]
                       [--seed N] [--force] [--json]
    torchrun --nproc_per_node N -m leapbot_lite.cli train policy --out runs/policy --json

``--set field=value`` overrides a field of STAGE's config (``train.lr=1e-3`` for a nested
one, ``isae.lambda_iso=0`` for a prerequisite stage); values are parsed as JSON where possible
and coerced to the field's type. An ``--out`` that holds something else (another stage, a
dataset, this stage built with other settings) is refused with nothing changed unless
``--force`` is given (it is then moved aside to ``.<name>.set-aside-<i>``, nothing deleted).
Ablations are overrides too: ``--set isae.lambda_iso=0`` (no SIGReg), ``--set use_semantic=false``,
``--set lambda_f=0``, ``--set mot.mask_variant=parity``.
With ``--json`` the command ends with one JSON line: the stage summary (training stages:
``steps``, ``final_loss``, ``losses``, ...) plus ``stage``, ``scale`` and ``out``.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import logging
import sys
from pathlib import Path
from typing import Any

from leapbot_lite.config import ConfigError, check, get_scale

log = logging.getLogger(__name__)


def add_arguments(p: argparse.ArgumentParser) -> None:
    from leapbot_lite.engine.pipeline import STAGES

    p.add_argument("stage", help=f"one of {', '.join(STAGES)}")
    p.add_argument(
        "--scale", default=None, help="toy | small | paper (default: $LEAPBOT_SCALE or toy)"
    )
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="output directory (default: the cached artifact directory of the stage)",
    )
    p.add_argument("--steps", type=int, default=None, help="override the preset's training steps")
    p.add_argument(
        "--resume", action="store_true", help="continue from the newest checkpoint in --out"
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="if --out holds something else (another stage's artifact, a dataset, other files, "
        "or this stage built with other settings), move it aside to .<name>.set-aside-<i> "
        "beside it and build afresh (without --force such a run is refused, nothing changed)",
    )
    p.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override a config field (repeatable; STAGE.FIELD for a prerequisite)",
    )
    p.add_argument("--seed", type=int, default=None, help="shorthand for --set seed=N")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true", help="end with one JSON line on stdout")


def parse_value(text: str, current: Any, field: str) -> Any:
    """Parse ``text`` (JSON if possible, else a string) and coerce it to ``current``'s type."""
    try:
        value = json.loads(text)
    except json.JSONDecodeError:
        value = {"none": None, "null": None, "true": True, "false": False}.get(text.lower(), text)
    if value is None or current is None:
        return value
    if isinstance(current, bool):
        check(isinstance(value, bool), field, "true or false", text)
    elif isinstance(current, int):
        check(isinstance(value, int) and not isinstance(value, bool), field, "an int", text)
    elif isinstance(current, float):
        check(
            isinstance(value, (int, float)) and not isinstance(value, bool), field, "a number", text
        )
        value = float(value)
    elif isinstance(current, str):
        value = text if not isinstance(value, str) else value
    elif isinstance(current, (tuple, list)):
        check(isinstance(value, list), field, "a JSON list, e.g. [1,2]", text)
        value = type(current)(value)
    return value


def current_value(cfg: Any, dotted: str, where: str) -> Any:
    """The value of field ``dotted`` (``a.b`` for nested configs) of ``cfg``; a clear error naming
    ``where`` and the valid fields if there is none."""
    obj = cfg
    for part in dotted.split("."):
        names = [f.name for f in dataclasses.fields(obj)] if dataclasses.is_dataclass(obj) else []
        check(
            part in names,
            f"{where}.{dotted}",
            f"a field of {type(obj).__name__} {sorted(names)}",
            part,
        )
        obj = getattr(obj, part)
    return obj


def build_overrides(args: argparse.Namespace, scale: str) -> dict[str, dict]:
    """``{stage: {field: value}}`` from ``--set`` and ``--seed``."""
    from leapbot_lite.engine.pipeline import STAGES, all_deps, stage_config

    stage = args.stage
    reachable = set(all_deps(stage)) | {stage}
    raw: dict[str, dict[str, Any]] = {}

    def put(target: str, field: str, value: Any, source: str) -> None:
        check(
            target in reachable,
            source,
            f"an option for {stage} or its prerequisites {sorted(reachable - {stage})}",
            f"{target}.{field}",
        )
        fields = raw.setdefault(target, {})
        check(field not in fields, f"{target}.{field}", "given once", f"again by {source}")
        fields[field] = value

    for item in args.sets:
        check("=" in item, "--set", "FIELD=VALUE", item)
        key, text = item.split("=", 1)
        head, _, rest = key.partition(".")
        target, field = (head, rest) if rest and head in STAGES else (stage, key)
        put(target, field, ("text", text), "--set")
    if args.seed is not None:
        put(stage, "seed", args.seed, "--seed")
    out: dict[str, dict] = {}
    for target, fields in raw.items():
        base = stage_config(target, scale)
        out[target] = {}
        for field, value in fields.items():
            current = current_value(base, field, target)
            if isinstance(value, tuple) and len(value) == 2 and value[0] == "text":
                value = parse_value(value[1], current, f"{target}.{field}")
            out[target][field] = value
    return out


def run(args: argparse.Namespace) -> int:
    from leapbot_lite.config import artifacts_root, config_to_dict
    from leapbot_lite.engine import distributed as D
    from leapbot_lite.engine.pipeline import (
        STAGES,
        check_target,
        ensure,
        run_stage,
        stage_key,
        stage_lock,
    )

    logging.basicConfig(
        level=logging.INFO, stream=sys.stderr, format="%(levelname)s %(name)s: %(message)s"
    )
    check(args.stage in STAGES, "stage", f"one of {list(STAGES)}", args.stage)
    check(args.steps is None or args.steps >= 1, "--steps", "an int >= 1", args.steps)
    scale = get_scale(args.scale)
    overrides = build_overrides(args, scale)
    if args.out is None:
        check(
            args.steps is None,
            "--out",
            "a directory when --steps is given (the cache holds presets only)",
            None,
        )
        out = artifacts_root() / scale / stage_key(args.stage, scale, overrides)
    else:
        out = args.out.expanduser().resolve()
    progress = not args.no_progress

    info = D.init_distributed()  # no-op without torchrun
    if not info.is_main:  # rank-0-only logging: other ranks report warnings and errors only
        logging.getLogger().setLevel(logging.WARNING)
    deps: dict[str, Path] = {}
    if info.is_main:
        with D.local_only():  # prerequisites are built by rank 0 alone, cached for every rank
            deps = {d: ensure(d, scale, overrides, progress) for d in STAGES[args.stage].deps}
    deps = D.broadcast_object({k: str(v) for k, v in deps.items()}, info)
    deps = {k: Path(v) for k, v in deps.items()}
    with contextlib.ExitStack() as stack:
        # one `leapbot train` per output directory; every rank learns whether rank 0 got it
        error = None
        if info.is_main:
            try:
                stack.enter_context(stage_lock(out, wait=False))
                if not args.force:  # refused before any rank writes (run_stage checks again)
                    error = check_target(args.stage, scale, out, overrides.get(args.stage, {}),
                                         args.steps, args.resume)
            except ConfigError as e:
                error = str(e)
        error = D.broadcast_object(error, info)
        if error is not None:
            raise ConfigError(error)
        summary = run_stage(
            args.stage,
            scale,
            out,
            deps,
            overrides.get(args.stage, {}),
            steps=args.steps,
            resume=args.resume,
            progress=progress,
            force=args.force,
        )
    for key in ("steps", "final_loss") if STAGES[args.stage].trains else ():
        if key not in summary:
            raise ConfigError(
                f"stage {args.stage}: summary: expected a {key!r} entry, got {sorted(summary)}"
            )
    if args.json and info.is_main:
        record = {"stage": args.stage, "scale": scale, "out": str(out), **config_to_dict(summary)}
        print(json.dumps(record, default=str), flush=True)
    # Leave the process group explicitly, after every rank is done: exiting with it alive can
    # abort a gloo rank at interpreter teardown (SIGABRT, "terminate called without an active
    # exception"). Only on success: tearing down while a peer is mid-collective can hang.
    D.barrier(info)
    D.shutdown(info)
    return 0
