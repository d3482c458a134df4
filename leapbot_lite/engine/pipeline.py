"""Pipeline stages cached by config hash: ``ensure(stage, scale)`` returns a stage's artifact.

The pipeline is ``demos -> suite -> jepa -> jepa-lora -> isae -> latents -> policy``; each stage
declares its prerequisites and ``ensure`` builds them first, so every notebook can run on its own
and the first one pays the cost. Artifacts live under ``artifacts_root()/<scale>/<stage>-<hash>``
where the hash covers the stage's config *and* its prerequisites' hashes (a changed encoder
invalidates everything downstream). A stage is complete when ``done.json`` exists (written
atomically last); an incomplete directory is resumed, never trusted.

A stage module provides two functions, named in ``STAGES``:

* ``config(scale: str, **overrides) -> dataclass``  - the stage's preset for that scale;
* ``build(ctx: StageContext) -> dict``              - writes into ``ctx.out_dir``, returns a
  JSON-able summary (stored in ``done.json``).
"""

from __future__ import annotations

import dataclasses
import fcntl
import importlib
import logging
import os
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from leapbot_lite.config import (
    ConfigError,
    artifacts_root,
    check,
    config_hash,
    config_to_dict,
    get_scale,
)
from leapbot_lite.io import atomic_write_json

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class StageSpec:
    deps: tuple[str, ...]
    config: str  # "module:function" (scale, **overrides) -> config dataclass
    build: str  # "module:function" (StageContext) -> dict
    trains: bool = True  # a Trainer run: its summary has ``steps`` and ``final_loss``


# name -> spec. Order is topological.
STAGES: dict[str, StageSpec] = {
    "demos": StageSpec(
        (), "leapbot_lite.data.stages:config", "leapbot_lite.data.stages:build", trains=False
    ),
    "suite": StageSpec(
        (), "leapbot_lite.jepa.stages:suite_config", "leapbot_lite.jepa.stages:build_suite",
        trains=False,
    ),
    "jepa": StageSpec(
        ("suite",), "leapbot_lite.jepa.stages:jepa_config", "leapbot_lite.jepa.stages:build_jepa"
    ),
    "jepa-lora": StageSpec(
        ("jepa", "demos"),
        "leapbot_lite.jepa.stages:lora_config",
        "leapbot_lite.jepa.stages:build_lora",
    ),
    "isae": StageSpec(
        ("jepa-lora", "demos"), "leapbot_lite.isae.stages:config", "leapbot_lite.isae.stages:build"
    ),
    "latents": StageSpec(
        ("jepa-lora", "isae", "demos"),
        "leapbot_lite.policy.stages:latents_config",
        "leapbot_lite.policy.stages:build_latents",
        trains=False,
    ),
    "policy": StageSpec(
        ("latents",),
        "leapbot_lite.policy.stages:policy_config",
        "leapbot_lite.policy.stages:build_policy",
    ),
    # Demonstration stage for the engine's tests and docs (not part of the paper's pipeline).
    "toy-regression": StageSpec(
        (), "leapbot_lite.engine.toy:config", "leapbot_lite.engine.toy:build"
    ),
}
PAPER_STAGES = tuple(s for s in STAGES if s != "toy-regression")


@dataclass
class StageContext:
    """Everything a stage's ``build`` needs. ``deps`` maps prerequisite name -> artifact dir."""

    name: str
    scale: str
    config: Any
    out_dir: Path
    deps: dict[str, Path] = field(default_factory=dict)
    steps: int | None = None  # override of the training steps (CLI --steps)
    resume: bool = True
    progress: bool = True


def _load(ref: str) -> Callable:
    module, func = ref.split(":")
    return getattr(importlib.import_module(module), func)


def apply_overrides(cfg: Any, overrides: dict[str, Any], where: str = "") -> Any:
    """``dataclasses.replace`` with (possibly dotted, nested) field names; validates names.

    ``apply_overrides(cfg, {"train.lr": 1e-3, "depth": 2})`` replaces ``cfg.train.lr`` and
    ``cfg.depth``; the dataclasses' ``__post_init__`` validation runs again.
    """
    if not overrides:
        return cfg
    check(
        dataclasses.is_dataclass(cfg),
        where or "config",
        "a dataclass config to override",
        type(cfg).__name__,
    )
    names = {f.name for f in dataclasses.fields(cfg)}
    direct, nested = {}, {}
    for key, value in overrides.items():
        head, _, rest = key.partition(".")
        check(
            head in names, f"{where}{head}", f"a field of {type(cfg).__name__} {sorted(names)}", key
        )
        if rest:
            nested.setdefault(head, {})[rest] = value
        else:
            direct[head] = value
    for head, sub in nested.items():
        direct[head] = apply_overrides(getattr(cfg, head), sub, f"{where}{head}.")
    return dataclasses.replace(cfg, **direct)


def stage_config(stage: str, scale: str | None = None, **overrides) -> Any:
    """The config of ``stage`` at ``scale``: the stage's preset with ``overrides`` applied.

    Plain field names are passed to the stage's ``config(scale, **overrides)`` (the contract);
    dotted names (``"train.lr"``) are applied to nested dataclasses afterwards. Unknown names
    raise ``ConfigError`` naming the field.
    """
    check(stage in STAGES, "stage", f"one of {list(STAGES)}", stage)
    scale = get_scale(scale)
    fn = _load(STAGES[stage].config)
    flat = {k: v for k, v in overrides.items() if "." not in k}
    dotted = {k: v for k, v in overrides.items() if "." in k}
    if flat:
        base = fn(scale)
        if dataclasses.is_dataclass(base):
            names = {f.name for f in dataclasses.fields(base)}
            for k in flat:
                check(
                    k in names,
                    f"{stage}.{k}",
                    f"a field of {type(base).__name__} {sorted(names)}",
                    k,
                )
    cfg = fn(scale, **flat)
    return apply_overrides(cfg, dotted, f"{stage}.")


def stage_key(stage: str, scale: str, overrides: dict[str, dict] | None = None) -> str:
    """``<stage>-<hash>``: the hash covers this config and, recursively, the prerequisites'."""
    overrides = overrides or {}
    spec = STAGES[stage]
    cfg = stage_config(stage, scale, **overrides.get(stage, {}))
    deps = {d: stage_key(dep_source(d, overrides), scale, overrides) for d in spec.deps}
    return f"{stage}-{config_hash({'config': config_to_dict(cfg), 'deps': deps})}"


SUBSTITUTE = "substitute"  # overrides key: {prerequisite: stage built in its place}


def dep_source(dep: str, overrides: dict | None) -> str:
    """The stage that provides prerequisite ``dep`` under ``overrides``.

    ``overrides={"substitute": {"jepa-lora": "jepa"}}`` feeds every consumer of the adapted
    encoder the base encoder instead (the "no Stage I" ablation): the consumers' ``ctx.deps``
    keep the name ``"jepa-lora"`` but point at the ``jepa`` artifact, and their keys change.
    """
    sub = (overrides or {}).get(SUBSTITUTE, {})
    return sub.get(dep, dep)


def all_deps(stage: str) -> list[str]:
    """Every transitive prerequisite of ``stage``, in build order."""
    out: list[str] = []
    for d in STAGES[stage].deps:
        for x in all_deps(d) + [d]:
            if x not in out:
                out.append(x)
    return out


def is_done(path: Path) -> bool:
    return (Path(path) / "done.json").exists()


def _rank() -> int:
    return int(os.environ.get("RANK", "0"))


def _distributed() -> bool:
    return int(os.environ.get("WORLD_SIZE", "1")) > 1 and not os.environ.get(_LOCAL_ONLY_ENV)


_LOCAL_ONLY_ENV = "LEAPBOT_LOCAL_ONLY"  # set by distributed.local_only(): one rank builds alone


@contextmanager
def stage_lock(out_dir: Path, timeout_s: float | None = None, wait: bool = True) -> Iterator[None]:
    """An exclusive ``flock`` on ``.<name>.lock`` beside ``out_dir``: one builder per stage.

    Waits for the other process (logging once), or with ``wait=False`` raises ``ConfigError``
    at once; under ``torchrun`` only rank 0 locks (all ranks build a training stage together).
    The OS releases the lock when its process dies, so a killed build never blocks a rerun.
    """
    if _distributed() and _rank() != 0:
        yield
        return
    out_dir = Path(out_dir)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    lock_path = out_dir.parent / f".{out_dir.name}.lock"
    with open(lock_path, "a+") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            if not wait:
                raise ConfigError(
                    f"{out_dir}: another process is building it (lock {lock_path} held)"
                ) from None
            log.info("waiting for another process building %s", out_dir)
            t0 = time.monotonic()
            while True:
                try:
                    fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
                    break
                except BlockingIOError:
                    if timeout_s is not None and time.monotonic() - t0 > timeout_s:
                        raise TimeoutError(
                            f"{lock_path}: still locked after {timeout_s} s"
                        ) from None
                    time.sleep(0.2)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def ensure(
    stage: str,
    scale: str | None = None,
    overrides: dict[str, dict] | None = None,
    progress: bool = True,
) -> Path:
    """Return the artifact directory of ``stage`` at ``scale``, building it (and deps) if needed.

    ``overrides`` maps a stage name to keyword overrides of its config, e.g.
    ``{"isae": {"lambda_iso": 0.0}}`` for the no-SIGReg ablation; downstream hashes change.
    An incomplete directory (no ``done.json``, e.g. a killed build) is resumed; a file lock
    makes concurrent callers (two notebooks) wait for one build instead of racing.
    """
    scale = get_scale(scale)
    check(stage in STAGES, "stage", f"one of {list(STAGES)}", stage)
    overrides = overrides or {}
    for name in overrides:
        check(name in STAGES or name == SUBSTITUTE, "overrides",
              f"stage names among {list(STAGES)} or {SUBSTITUTE!r}", name)
    for dep, src in overrides.get(SUBSTITUTE, {}).items():
        check(dep in STAGES and src in STAGES, f"overrides.{SUBSTITUTE}",
              "a mapping of stage names to stage names", {dep: src})
    out = artifacts_root() / scale / stage_key(stage, scale, overrides)
    if is_done(out):
        return out
    deps = {d: ensure(dep_source(d, overrides), scale, overrides, progress)
            for d in STAGES[stage].deps}
    with stage_lock(out):
        if not is_done(out):  # another process may have finished it while we waited
            run_stage(
                stage, scale, out, deps, overrides.get(stage, {}), resume=True, progress=progress
            )
    return out


def run_stage(
    stage: str,
    scale: str,
    out_dir: Path,
    deps: dict[str, Path],
    overrides: dict | None = None,
    steps: int | None = None,
    resume: bool = True,
    progress: bool = True,
) -> dict:
    """Build one stage into ``out_dir`` and mark it done; returns the stage's summary.

    A stale ``done.json`` is removed first, so an interrupted rebuild is never mistaken for a
    finished one. Under ``torchrun`` every rank runs ``build`` (the Trainer shards the work);
    only rank 0 writes ``done.json``.
    """
    cfg = stage_config(stage, scale, **(overrides or {}))
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    done = out_dir / "done.json"
    if done.exists() and _rank() == 0:
        done.unlink()
    log.info("building stage %s (%s) into %s", stage, scale, out_dir)
    ctx = StageContext(
        stage, scale, cfg, out_dir, deps, steps=steps, resume=resume, progress=progress
    )
    summary = _load(STAGES[stage].build)(ctx)
    record = {
        "stage": stage,
        "scale": scale,
        "config": config_to_dict(cfg) if dataclasses.is_dataclass(cfg) else cfg,
        "deps": {k: str(v) for k, v in deps.items()},
        "steps_override": steps,
        "summary": summary,
    }
    if _rank() == 0 or not _distributed():
        atomic_write_json(done, record)
    return summary
