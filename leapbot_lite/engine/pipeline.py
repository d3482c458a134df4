"""Pipeline stages cached by config hash: ``ensure(stage, scale)`` returns a stage's artifact.

The pipeline is ``demos -> suite -> jepa -> jepa-lora -> isae -> latents -> policy``; each stage
declares its prerequisites and ``ensure`` builds them first, so every notebook can run on its own
and the first one pays the cost. Artifacts live under ``artifacts_root()/<scale>/<stage>-<hash>``
where the hash covers the stage's config *and* its prerequisites' hashes (a changed encoder
invalidates everything downstream). A stage is complete when ``done.json`` exists (written
atomically last, with the SHA-256 of every ``*.safetensors`` the stage left); an incomplete
directory is resumed, never trusted. ``stage.json`` (written before the build touches anything)
says which stage and config a directory is being built for.

Before writing into an existing directory, :func:`run_stage` checks what it holds
(:func:`check_target`): another stage's artifact, a dataset or other files, a finished artifact
built with other settings, or a resume with other settings is refused with one
``ConfigError`` line naming the directory, every byte left as it was (with ``force=True`` the
directory is set aside first instead: renamed to ``.<name>.set-aside-<i>`` beside it, nothing
deleted). ``ensure`` sets such a directory aside and builds.

A stage module provides two functions, named in ``STAGES``:

* ``config(scale: str) -> dataclass``  - the stage's preset for that scale (a training stage's
  config nests its model config and the engine's ``TrainConfig`` as ``train``; overrides are
  applied by dotted path with :func:`leapbot_lite.config.apply_overrides`);
* ``build(ctx: StageContext) -> dict``              - writes into ``ctx.out_dir``, returns a
  JSON-able summary (stored in ``done.json``).
"""

from __future__ import annotations

import dataclasses
import fcntl
import importlib
import json
import logging
import os
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from leapbot_lite.config import (  # noqa: F401  (apply_overrides re-exported)
    ConfigError,
    apply_overrides,
    artifacts_root,
    check,
    config_hash,
    config_to_dict,
    diff_configs,
    get_scale,
)
from leapbot_lite.io import atomic_write_json, file_sha256, read_json

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class StageSpec:
    deps: tuple[str, ...]
    config: str  # "module:function" (scale) -> the preset config dataclass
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
    # A picture of ISAE latents (not in the paper): a decoder probe, trained on the latents.
    "decoder": StageSpec(
        ("latents",), "leapbot_lite.policy.decoder:config", "leapbot_lite.policy.decoder:build"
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

    def train_config(self):
        """``config.train`` with ``--steps`` applied (a training stage's TrainConfig)."""
        train = self.config.train
        return train if self.steps is None else dataclasses.replace(train, steps=self.steps)


def _load(ref: str) -> Callable:
    module, func = ref.split(":")
    return getattr(importlib.import_module(module), func)


def stage_config(stage: str, scale: str | None = None, **overrides) -> Any:
    """The config of ``stage`` at ``scale``: the stage's preset with ``overrides`` (dotted
    field paths, ``"train.lr"``; values or command-line text) applied by
    :func:`leapbot_lite.config.apply_overrides`. Unknown names raise ``ConfigError``."""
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
    """Every config ``stage`` needs, resolved once: ``{stage name: config}`` for ``stage`` and
    the prerequisites it builds (after substitutes), plus ``"substitute"`` (the mapping).

    This is what :func:`ensure`, :func:`stage_key`, :func:`check_target` and :func:`run_stage`
    take as ``configs``: a caller that resolves once (``leapbot`` verbs, ``reproduce``) passes
    it down and no preset is rebuilt below it.
    """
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
    """What ``out_dir`` holds: ``(kind, record)`` without changing anything.

    kind: ``"empty"`` (absent or empty), ``"finished"`` / ``"building"`` (a stage's
    ``done.json`` / ``stage.json``: record is that file), ``"run"`` (a training run without a
    stage record: ``checkpoints/`` or ``config.json``), ``"dataset"`` (``manifest.json`` +
    ``episode_*.npz``, a ``leapbot demos`` output) or ``"other"``.
    """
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
    """What ``stage.json`` / ``done.json`` say about a build (``done.json`` adds the summary
    and the weight digests)."""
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


def check_target(
    stage: str,
    scale: str,
    out_dir: Path,
    overrides: dict | None = None,
    steps: int | None = None,
    resume: bool = True,
    own_only: bool = False,
    cfg: Any = None,
) -> str | None:
    """``None`` if ``stage`` may be built into ``out_dir``, else the one-line reason it may not.

    Allowed: an empty directory; this stage's unfinished build (with the same settings when
    resuming; a non-training stage always resumes its files); this stage's finished artifact
    with the same settings; a training run without stage record (the Trainer checks its
    checkpoint) and, for ``demos``, a dataset (the generator checks its manifest), unless
    ``own_only``. ``cfg``: the stage's resolved config (default: the preset with
    ``overrides``). Reads only.
    """
    if cfg is None:
        cfg = stage_config(stage, scale, **(overrides or {}))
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


def _rank() -> int:
    return int(os.environ.get("RANK", "0"))


def _distributed() -> bool:
    return int(os.environ.get("WORLD_SIZE", "1")) > 1 and not os.environ.get(_LOCAL_ONLY_ENV)


_LOCAL_ONLY_ENV = "LEAPBOT_LOCAL_ONLY"  # set by distributed.local_only(): one rank builds alone


@contextmanager
def stage_lock(out_dir: Path, timeout_s: float | None = None, wait: bool = True) -> Iterator[None]:
    """An exclusive ``flock`` on ``.<name>.lock`` beside ``out_dir``: one builder per stage.

    Waits for the other process (logging once; ``TimeoutError`` after ``timeout_s``), or with
    ``wait=False`` raises ``ConfigError`` naming ``out_dir`` at once; under ``torchrun`` only
    rank 0 locks (all ranks build a training stage together). The holder deletes the lock file
    before unlocking it; a waiter that then gets the lock on the deleted file sees that the
    path no longer names it and starts over. The OS releases the lock when its process dies,
    so a killed build never blocks a rerun (its lock file stays until the next build).
    """
    if _distributed() and _rank() != 0:
        yield
        return
    out_dir = Path(out_dir)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    lock_path = out_dir.parent / f".{out_dir.name}.lock"
    fd = _acquire(lock_path, out_dir, timeout_s, wait)
    try:
        yield
    finally:
        try:
            os.unlink(lock_path)  # while still locked: no one can lock this file and keep it
        finally:
            os.close(fd)  # releases the lock


def _acquire(lock_path: Path, out_dir: Path, timeout_s: float | None, wait: bool) -> int:
    """Open and lock ``lock_path``; returns the descriptor of the file the path still names.

    Without ``timeout_s`` the wait is a blocking ``flock``; with it, a 0.1 s poll.
    """
    t0, logged = time.monotonic(), False
    while True:
        fd = os.open(lock_path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o666)
        try:
            locked = _flock(fd, block=False)
            if not locked and not wait:
                raise ConfigError(
                    f"{out_dir}: another process is building it (lock {lock_path} held)"
                )
            if not locked and not logged:
                log.info("waiting for another process building %s", out_dir)
                logged = True
            if not locked and timeout_s is None:
                locked = _flock(fd, block=True)
            if locked and _names(lock_path, fd):
                return fd
        except BaseException:
            os.close(fd)
            raise
        os.close(fd)  # not locked yet, or locked a file its holder has deleted: start over
        if not locked:
            if time.monotonic() - t0 > timeout_s:
                raise TimeoutError(f"{lock_path}: still locked after {timeout_s} s")
            time.sleep(0.1)


def _flock(fd: int, block: bool) -> bool:
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | (0 if block else fcntl.LOCK_NB))
    except BlockingIOError:
        return False
    return True


def _names(path: Path, fd: int) -> bool:
    """Whether ``path`` still names the file open as ``fd``."""
    try:
        return os.path.samestat(os.fstat(fd), os.stat(path))
    except FileNotFoundError:
        return False


def ensure(
    stage: str,
    scale: str | None = None,
    overrides: dict[str, dict] | None = None,
    progress: bool = True,
    configs: dict | None = None,
) -> Path:
    """Return the artifact directory of ``stage`` at ``scale``, building it (and deps) if needed.

    ``overrides`` maps a stage name to overrides of its config by dotted field path, e.g.
    ``{"isae": {"model.lambda_iso": 0.0}}`` for the no-SIGReg ablation (downstream hashes
    change); or pass ``configs``, the :func:`resolve` of the same call, to skip resolving.
    An incomplete directory (no ``done.json``, e.g. a killed build) is resumed; a file lock
    makes concurrent callers (two notebooks) wait for one build instead of racing. A cache
    directory that holds something else (files written there by hand, e.g. ``leapbot demos
    --out`` with other settings, or another config's record) is renamed aside, not resumed.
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


def run_stage(
    stage: str,
    scale: str,
    out_dir: Path,
    deps: dict[str, Path],
    overrides: dict | None = None,
    steps: int | None = None,
    resume: bool = True,
    progress: bool = True,
    force: bool = False,
    cfg: Any = None,
) -> dict:
    """Build one stage into ``out_dir`` and mark it done; returns the stage's summary.

    First :func:`check_target`: a directory this build may not write into raises
    ``ConfigError`` with nothing changed, or with ``force`` is set aside (renamed, nothing
    deleted) and built afresh. Then ``stage.json`` is written and a stale ``done.json``
    removed, so an interrupted rebuild is never mistaken for a finished one; a ``ConfigError``
    from the build itself takes that record back. Under ``torchrun`` every rank runs ``build``
    (the Trainer shards the work); only rank 0 checks and writes the records. ``cfg``: the
    stage's resolved config (default: the preset with ``overrides``).
    """
    if cfg is None:
        cfg = stage_config(stage, scale, **(overrides or {}))
    out_dir = Path(out_dir)
    main = _rank() == 0 or not _distributed()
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
        if done.exists():
            done.unlink()
    log.info("building stage %s (%s) into %s", stage, scale, out_dir)
    ctx = StageContext(
        stage, scale, cfg, out_dir, deps, steps=steps, resume=resume, progress=progress
    )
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
