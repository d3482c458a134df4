"""Pipeline stages cached by config hash: ``ensure(stage, scale)`` returns a stage's artifact.

``demos -> suite -> jepa -> jepa-lora -> isae -> latents -> policy``: ``ensure`` builds a stage's
prerequisites first. Artifacts live in ``artifacts_root()/<scale>/<stage>-<hash>``, the hash
covering the stage's config and its prerequisites' hashes. ``stage.json`` is written before a
build touches anything; ``done.json`` (written last, with the SHA-256 of every
``*.safetensors``) marks it complete; an incomplete directory is resumed. A directory that holds
something else is refused (:func:`check_target`), unchanged, or set aside with ``force``
(renamed to ``.<name>.set-aside-<i>``, nothing deleted).

A stage module provides, named in ``STAGES``, ``config(scale) -> dataclass`` (a training stage's
nests a ``TrainConfig`` as ``train``) and ``build(ctx: StageContext) -> dict`` (writes into
``ctx.out_dir``, returns a JSON-able summary stored in ``done.json``).
"""

from __future__ import annotations

import dataclasses
import fcntl
import importlib
import json
import logging
import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from leapbot_lite.config import (
    ConfigError,
    apply_overrides,
    artifacts_root,
    check,
    config_hash,
    config_to_dict,
    diff_configs,
    get_scale,
    seed_everything,
)
from leapbot_lite.io import atomic_write_json, file_sha256, read_json

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class StageSpec:
    deps: tuple[str, ...]
    config: str  # "module:function" (scale) -> the preset config dataclass
    build: str  # "module:function" (StageContext) -> dict
    trains: bool = True  # a Trainer run: its summary has ``steps`` and ``final_loss``


def _spec(deps: tuple[str, ...], module: str, config: str, build: str, trains: bool = True):
    """The :class:`StageSpec` of functions ``config`` and ``build`` of ``leapbot_lite.module``."""
    module = f"leapbot_lite.{module}"
    return StageSpec(deps, f"{module}:{config}", f"{module}:{build}", trains)


# name -> spec. Order is topological.
STAGES: dict[str, StageSpec] = {
    "demos": _spec((), "data.stages", "config", "build", trains=False),
    "suite": _spec((), "jepa.stages", "suite_config", "build_suite", trains=False),
    "jepa": _spec(("suite",), "jepa.stages", "jepa_config", "build_jepa"),
    "jepa-lora": _spec(("jepa", "demos"), "jepa.stages", "lora_config", "build_lora"),
    "isae": _spec(("jepa-lora", "demos"), "isae.stages", "config", "build"),
    "latents": _spec(("jepa-lora", "isae", "demos"), "policy.stages", "latents_config",
                     "build_latents", trains=False),
    "policy": _spec(("latents",), "policy.stages", "policy_config", "build_policy"),
    # A picture of ISAE latents (not in the paper): a decoder probe, trained on the latents.
    "decoder": _spec(("latents",), "policy.decoder", "config", "build"),
    # Demonstration stage for the engine's tests (not part of the paper's pipeline).
    "toy-regression": _spec((), "engine.toy", "config", "build"),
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

    def train_config(self):
        """``config.train`` with ``--steps`` applied (a training stage's TrainConfig)."""
        train = self.config.train
        return train if self.steps is None else dataclasses.replace(train, steps=self.steps)

    def seed(self) -> None:
        """Seed every RNG with the training seed (before the stage builds its model)."""
        seed_everything(self.config.train.seed)

    def fit(self, model, dataset, config_record, train=None, **kw):
        """Train ``model`` on ``dataset`` with the engine's Trainer into ``out_dir`` (``train``:
        default :meth:`train_config`; ``kw``: more Trainer arguments) -> ``TrainResult``."""
        from leapbot_lite.engine.trainer import Trainer

        trainer = Trainer(model, dataset, train or self.train_config(), self.out_dir,
                          config_record=config_record, **kw)
        return trainer.fit(resume=self.resume, progress=self.progress)


def _load(ref: str) -> Callable:
    module, func = ref.split(":")
    return getattr(importlib.import_module(module), func)


def stage_config(stage: str, scale: str | None = None, **overrides) -> Any:
    """The preset of ``stage`` at ``scale`` with ``overrides`` (dotted field paths, values or
    command-line text) applied by :func:`leapbot_lite.config.apply_overrides`."""
    check(stage in STAGES, "stage", f"one of {list(STAGES)}", stage)
    cfg = _load(STAGES[stage].config)(get_scale(scale))
    return apply_overrides(cfg, overrides, f"{stage}.")


def check_overrides(overrides: dict | None) -> dict:
    """``overrides`` (``{stage: {dotted field: value}}`` plus ``"substitute"``) with its stage
    names checked; ``{}`` for None."""
    overrides = overrides or {}
    check(isinstance(overrides, dict), "overrides", "a dict {stage: {field: value}}",
          type(overrides).__name__)
    for name, sub in overrides.items():
        check(name in STAGES or name == SUBSTITUTE, "overrides",
              f"stage names among {list(STAGES)} or {SUBSTITUTE!r}", name)
        check(isinstance(sub, dict), f"overrides.{name}", "a dict", type(sub).__name__)
    for dep, src in overrides.get(SUBSTITUTE, {}).items():
        check(dep in STAGES and src in STAGES, f"overrides.{SUBSTITUTE}",
              "a mapping of stage names to stage names", {dep: src})
    return overrides


def resolve(stage: str, scale: str, overrides: dict | None = None) -> dict[str, Any]:
    """Every config ``stage`` needs, resolved once (the ``configs`` of :func:`ensure` and
    :func:`stage_key`): ``{stage name: config}`` for ``stage`` and the prerequisites it builds
    (after substitutes), plus ``"substitute"`` (the mapping)."""
    overrides = check_overrides(overrides)
    plan: dict[str, Any] = {SUBSTITUTE: dict(overrides.get(SUBSTITUTE, {}))}

    def walk(name: str) -> None:
        if name in plan:
            return
        plan[name] = stage_config(name, scale, **overrides.get(name, {}))
        for d in STAGES[name].deps:
            walk(dep_source(d, overrides))

    check(stage in STAGES, "stage", f"one of {list(STAGES)}", stage)
    walk(stage)
    return plan


def _configs(stage: str, scale: str, overrides: dict | None, configs: dict | None) -> dict:
    if configs is not None and stage in configs:
        return configs
    return resolve(stage, scale, overrides)


def stage_key(stage: str, scale: str, overrides: dict[str, dict] | None = None,
              configs: dict | None = None) -> str:
    """``<stage>-<hash>``: the hash covers this config and, recursively, the prerequisites'."""
    configs = _configs(stage, scale, overrides, configs)
    deps = {d: stage_key(dep_source(d, configs), scale, configs=configs)
            for d in STAGES[stage].deps}
    return f"{stage}-{config_hash({'config': config_to_dict(configs[stage]), 'deps': deps})}"


SUBSTITUTE = "substitute"  # overrides key: {prerequisite: stage built in its place}


def dep_source(dep: str, overrides: dict | None) -> str:
    """The stage that provides prerequisite ``dep`` under ``overrides``: with
    ``{"substitute": {"jepa-lora": "jepa"}}`` (the "no Stage I" ablation) the consumers'
    ``ctx.deps["jepa-lora"]`` is the ``jepa`` artifact, and their keys change."""
    return (overrides or {}).get(SUBSTITUTE, {}).get(dep, dep)


def all_deps(stage: str) -> list[str]:
    """Every transitive prerequisite of ``stage``, in build order."""
    return list(dict.fromkeys(x for d in STAGES[stage].deps for x in [*all_deps(d), d]))


DONE = "done.json"
STAGE_RECORD = "stage.json"


def is_done(path: Path) -> bool:
    return (Path(path) / DONE).exists()


def _read_record(path: Path) -> dict:
    record = read_json(path, "a stage record (JSON)")
    check(isinstance(record, dict) and isinstance(record.get("stage"), str), str(path),
          "a stage record with a 'stage' name", type(record).__name__)
    return record


def describe_dir(out_dir: Path) -> tuple[str, dict | None]:
    """What ``out_dir`` holds, ``(kind, record)``: ``"empty"``, ``"finished"`` /
    ``"building"`` (record: its ``done.json`` / ``stage.json``), ``"run"`` (``checkpoints/`` or
    ``config.json``), ``"dataset"`` (a ``leapbot demos`` output) or ``"other"``."""
    out_dir = Path(out_dir)
    if not out_dir.is_dir():
        check(not out_dir.exists(), str(out_dir), "a directory", "a file")
        return "empty", None
    # hidden temporaries of an interrupted atomic write (io.atomic_path) do not count
    names = {p.name for p in out_dir.iterdir()
             if not (p.name.startswith(".") and p.name.endswith(".tmp"))}
    if DONE in names:
        return "finished", _read_record(out_dir / DONE)
    if STAGE_RECORD in names:
        return "building", _read_record(out_dir / STAGE_RECORD)
    if not names:
        return "empty", None
    if "manifest.json" in names and any(n.startswith("episode_") for n in names):
        return "dataset", None
    if "checkpoints" in names or "config.json" in names:
        return "run", None
    return "other", None


def _holds(out_dir: Path, kind: str, record: dict | None) -> str:
    if kind in ("finished", "building"):
        state = "a finished" if kind == "finished" else "an unfinished"
        return f"{state} {record['stage']!r} stage ({DONE if kind == 'finished' else STAGE_RECORD})"
    if kind == "dataset":
        n = len(list(Path(out_dir).glob("episode_*.npz")))
        return f"a demos dataset (manifest.json, {n} episode files)"
    if kind == "run":
        return "a training run without a stage record (config.json / checkpoints/)"
    names = sorted(p.name for p in Path(out_dir).iterdir() if not p.name.endswith(".tmp"))
    return f"{len(names)} other entries ({', '.join(names[:4])}{', ...' if len(names) > 4 else ''})"


def stage_record(stage: str, scale: str, cfg: Any, deps: dict, steps: int | None) -> dict:
    """What ``stage.json`` / ``done.json`` say about a build."""
    return json.loads(json.dumps({
        "stage": stage,
        "scale": scale,
        "config": config_to_dict(cfg) if dataclasses.is_dataclass(cfg) else cfg,
        "deps": {k: str(v) for k, v in deps.items()},
        "steps_override": steps,
    }, default=str))


def record_diffs(stored: dict, wanted: dict, ignore: tuple[str, ...] = ()) -> list[str]:
    """``"stage.field: stored != wanted"`` for every setting that differs (deps paths aside;
    fields whose last name is in ``ignore`` are left out)."""
    stage = wanted["stage"]
    diffs = [d for d in diff_configs(stored.get("config") or {}, wanted["config"], f"{stage}.")
             if d.split(":")[0].rsplit(".", 1)[-1] not in ignore]
    for key in ("scale", "steps_override"):
        if stored.get(key) != wanted[key]:
            diffs.append(f"{key}: {stored.get(key)!r} != {wanted[key]!r}")
    return diffs


def check_target(stage: str, scale: str, out_dir: Path, cfg: Any, steps: int | None = None,
                 resume: bool = True, own_only: bool = False) -> str | None:
    """``None`` if ``stage`` (config ``cfg``) may be built into ``out_dir``, else the one-line
    reason (reads only).

    Allowed: an empty directory; this stage's unfinished build (same settings when resuming; a
    non-training stage always resumes); its finished artifact with the same settings; unless
    ``own_only``, a training run without stage record and, for ``demos``, a dataset (their own
    checks follow).
    """
    kind, record = describe_dir(out_dir)
    if kind == "empty":
        return None
    holds = _holds(out_dir, kind, record)
    if kind in ("finished", "building") and record["stage"] == stage:
        resumes = resume or not STAGES[stage].trains
        if kind == "building" and not resumes:
            return None  # a fresh run of this stage over its own unfinished build
        ignore: tuple[str, ...] = ()
        if STAGES[stage].trains and resume:
            from leapbot_lite.engine.train_config import RESUME_IGNORED as ignore
        diffs = record_diffs(record, stage_record(stage, scale, cfg, {}, steps), ignore)
        if not diffs:
            return None
        return (f"{out_dir}: holds {holds} built with other settings (stored != requested: "
                f"{'; '.join(diffs[:4])}); use the same settings, another --out, or --force to "
                "replace it")
    if not own_only and (kind == "run" or (kind == "dataset" and stage == "demos")):
        return None
    return (f"{out_dir}: holds {holds}, not a {stage!r} build; use another --out, or --force to "
            "replace its contents")


def _refusal(stage: str, scale: str, out_dir: Path, cfg: Any, **kw) -> str | None:
    """:func:`check_target`, with an unreadable stage record as one more reason."""
    try:
        return check_target(stage, scale, out_dir, cfg=cfg, **kw)
    except ConfigError as e:
        return str(e)


def _set_aside(out_dir: Path, reason: str) -> Path:
    """Rename ``out_dir`` to a free ``.<name>.set-aside-<i>`` beside it (nothing deleted)."""
    i = 1
    while (dest := out_dir.parent / f".{out_dir.name}.set-aside-{i}").exists():
        i += 1
    os.rename(out_dir, dest)
    log.warning("%s; moved it to %s and building afresh", reason, dest)
    return dest


_LOCAL_ONLY_ENV = "LEAPBOT_LOCAL_ONLY"  # set by distributed.local_only(): one rank builds alone


def _is_main() -> bool:
    """Rank 0 of a ``torchrun`` run, or the only process."""
    distributed = int(os.environ.get("WORLD_SIZE", "1")) > 1 and not os.environ.get(_LOCAL_ONLY_ENV)
    return not distributed or int(os.environ.get("RANK", "0")) == 0


@contextmanager
def stage_lock(out_dir: Path, wait: bool = True) -> Iterator[None]:
    """An exclusive ``flock`` on ``.<name>.lock`` beside ``out_dir``: one builder per stage.

    Waits for the other process (``wait=False``: raises ``ConfigError`` at once); under
    ``torchrun`` only rank 0 locks. The holder deletes the lock file before unlocking it; a
    waiter that then locks the deleted file starts over. The OS releases the lock of a killed
    process.
    """
    if not _is_main():
        yield
        return
    out_dir = Path(out_dir)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    lock_path = out_dir.parent / f".{out_dir.name}.lock"
    fd = _acquire(lock_path, out_dir, wait)
    try:
        yield
    finally:
        try:
            os.unlink(lock_path)  # while still locked: no one can lock this file and keep it
        finally:
            os.close(fd)  # releases the lock


def _acquire(lock_path: Path, out_dir: Path, wait: bool) -> int:
    """Open and lock ``lock_path``; returns the descriptor of the file the path still names."""
    logged = False
    while True:
        fd = os.open(lock_path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o666)
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                if not wait:
                    raise ConfigError(
                        f"{out_dir}: another process is building it (lock {lock_path} held)"
                    ) from None
                if not logged:
                    log.info("waiting for another process building %s", out_dir)
                    logged = True
                fcntl.flock(fd, fcntl.LOCK_EX)
            if os.path.samestat(os.fstat(fd), os.stat(lock_path)):
                return fd
        except FileNotFoundError:  # its holder deleted the file we locked
            pass
        except BaseException:
            os.close(fd)
            raise
        os.close(fd)  # locked a file its holder has deleted: start over


def ensure(stage: str, scale: str | None = None, overrides: dict[str, dict] | None = None,
           progress: bool = True, configs: dict | None = None) -> Path:
    """The artifact directory of ``stage`` at ``scale``, built (with its deps) if needed.

    ``overrides``: ``{stage: {dotted field: value}}``, e.g. ``{"isae": {"model.lambda_iso":
    0.0}}`` (no SIGReg); or ``configs``, the :func:`resolve` of the same call. An incomplete
    directory is resumed; a file lock makes concurrent callers wait for one build; a directory
    that holds something else is set aside.
    """
    scale = get_scale(scale)
    check(stage in STAGES, "stage", f"one of {list(STAGES)}", stage)
    return _ensure(stage, scale, _configs(stage, scale, overrides, configs), progress)


def _ensure(stage: str, scale: str, configs: dict, progress: bool) -> Path:
    cfg = configs[stage]
    out = artifacts_root() / scale / stage_key(stage, scale, configs=configs)
    if is_done(out) and _refusal(stage, scale, out, cfg, resume=False) is None:  # exactly this
        return out
    deps = {d: _ensure(dep_source(d, configs), scale, configs, progress)
            for d in STAGES[stage].deps}
    with stage_lock(out):
        reason = _refusal(stage, scale, out, cfg, own_only=True)
        if reason is not None:
            _set_aside(out, reason)
        if not is_done(out):  # another process may have finished it while we waited
            run_stage(stage, scale, out, deps, resume=True, progress=progress, cfg=cfg)
    return out


def _take_back_record(out_dir: Path, created: bool, had_record: bool) -> None:
    """Remove the ``stage.json`` a refused build left, and ``out_dir`` if this build created it
    and nothing else is in it; files the build or an earlier run wrote stay."""
    if had_record or any(p.name != STAGE_RECORD for p in out_dir.iterdir()):
        return
    (out_dir / STAGE_RECORD).unlink(missing_ok=True)
    if created:
        out_dir.rmdir()


def run_stage(stage: str, scale: str, out_dir: Path, deps: dict[str, Path],
              overrides: dict | None = None, steps: int | None = None, resume: bool = True,
              progress: bool = True, force: bool = False, cfg: Any = None) -> dict:
    """Build one stage into ``out_dir`` and mark it done; returns the stage's summary.

    A directory :func:`check_target` refuses raises ``ConfigError`` (``force``: is set aside).
    ``stage.json`` is written and a stale ``done.json`` removed first; a ``ConfigError`` from
    the build takes that record back. Under ``torchrun`` every rank builds; rank 0 alone checks
    and writes the records. ``cfg``: the resolved config (default: preset with ``overrides``).
    """
    if cfg is None:
        cfg = stage_config(stage, scale, **(overrides or {}))
    out_dir = Path(out_dir)
    main = _is_main()
    record = stage_record(stage, scale, cfg, deps, steps)
    done = out_dir / DONE
    created, had_record = not out_dir.exists(), (out_dir / STAGE_RECORD).exists()
    if main:
        reason = check_target(stage, scale, out_dir, steps=steps, resume=resume, cfg=cfg)
        if reason is not None:
            if not force:
                raise ConfigError(reason)
            _set_aside(out_dir, f"--force: {reason}")
        out_dir.mkdir(parents=True, exist_ok=True)
        atomic_write_json(out_dir / STAGE_RECORD, record)
        done.unlink(missing_ok=True)
    log.info("building stage %s (%s) into %s", stage, scale, out_dir)
    ctx = StageContext(stage, scale, cfg, out_dir, deps, steps=steps, resume=resume,
                       progress=progress)
    try:
        summary = _load(STAGES[stage].build)(ctx)
    except ConfigError:
        if main:   # refused by the build's own checks: take back the record written above
            _take_back_record(out_dir, created, had_record)
        raise
    if main:
        digests = {p.name: file_sha256(p) for p in sorted(out_dir.glob("*.safetensors"))}
        atomic_write_json(done, {**record, "summary": summary, "sha256": digests})
        (out_dir / STAGE_RECORD).unlink()
    return summary
