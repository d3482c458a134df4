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
import importlib
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from leapbot_lite.config import artifacts_root, check, config_hash, config_to_dict, get_scale
from leapbot_lite.io import atomic_write_json

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class StageSpec:
    deps: tuple[str, ...]
    config: str  # "module:function" (scale, **overrides) -> config dataclass
    build: str  # "module:function" (StageContext) -> dict


# name -> spec. Order is topological.
STAGES: dict[str, StageSpec] = {
    "demos": StageSpec((), "leapbot_lite.data.stages:config", "leapbot_lite.data.stages:build"),
    "suite": StageSpec((), "leapbot_lite.jepa.stages:suite_config", "leapbot_lite.jepa.stages:build_suite"),
    "jepa": StageSpec(("suite",), "leapbot_lite.jepa.stages:jepa_config", "leapbot_lite.jepa.stages:build_jepa"),
    "jepa-lora": StageSpec(
        ("jepa", "demos"), "leapbot_lite.jepa.stages:lora_config", "leapbot_lite.jepa.stages:build_lora"
    ),
    "isae": StageSpec(
        ("jepa-lora", "demos"), "leapbot_lite.isae.stages:config", "leapbot_lite.isae.stages:build"
    ),
    "latents": StageSpec(
        ("jepa-lora", "isae", "demos"),
        "leapbot_lite.policy.stages:latents_config",
        "leapbot_lite.policy.stages:build_latents",
    ),
    "policy": StageSpec(
        ("latents",), "leapbot_lite.policy.stages:policy_config", "leapbot_lite.policy.stages:build_policy"
    ),
    # Demonstration stage for the engine's tests and docs (not part of the paper's pipeline).
    "toy-regression": StageSpec((), "leapbot_lite.engine.toy:config", "leapbot_lite.engine.toy:build"),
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


def stage_config(stage: str, scale: str | None = None, **overrides) -> Any:
    check(stage in STAGES, "stage", f"one of {list(STAGES)}", stage)
    return _load(STAGES[stage].config)(get_scale(scale), **overrides)


def stage_key(stage: str, scale: str, overrides: dict[str, dict] | None = None) -> str:
    """``<stage>-<hash>``: the hash covers this config and, recursively, the prerequisites'."""
    overrides = overrides or {}
    spec = STAGES[stage]
    cfg = stage_config(stage, scale, **overrides.get(stage, {}))
    deps = {d: stage_key(d, scale, overrides) for d in spec.deps}
    return f"{stage}-{config_hash({'config': config_to_dict(cfg), 'deps': deps})}"


def is_done(path: Path) -> bool:
    return (Path(path) / "done.json").exists()


def ensure(
    stage: str,
    scale: str | None = None,
    overrides: dict[str, dict] | None = None,
    progress: bool = True,
) -> Path:
    """Return the artifact directory of ``stage`` at ``scale``, building it (and deps) if needed.

    ``overrides`` maps a stage name to keyword overrides of its config, e.g.
    ``{"isae": {"lambda_iso": 0.0}}`` for the no-SIGReg ablation; downstream hashes change.
    """
    scale = get_scale(scale)
    check(stage in STAGES, "stage", f"one of {list(STAGES)}", stage)
    overrides = overrides or {}
    out = artifacts_root() / scale / stage_key(stage, scale, overrides)
    if is_done(out):
        return out
    deps = {d: ensure(d, scale, overrides, progress) for d in STAGES[stage].deps}
    run_stage(stage, scale, out, deps, overrides.get(stage, {}), progress=progress)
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
    """Build one stage into ``out_dir`` and mark it done; returns the stage's summary."""
    cfg = stage_config(stage, scale, **(overrides or {}))
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    log.info("building stage %s (%s) into %s", stage, scale, out_dir)
    ctx = StageContext(stage, scale, cfg, out_dir, deps, steps=steps, resume=resume, progress=progress)
    summary = _load(STAGES[stage].build)(ctx)
    record = {
        "stage": stage,
        "scale": scale,
        "config": config_to_dict(cfg) if dataclasses.is_dataclass(cfg) else cfg,
        "deps": {k: str(v) for k, v in deps.items()},
        "summary": summary,
    }
    atomic_write_json(out_dir / "done.json", record)
    return summary
