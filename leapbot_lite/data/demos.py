"""Expert demonstrations: run the scripted expert and write an episode directory, resumably.

``generate_demos(out_dir, cfg, episodes=N, seed=S)`` rolls out ``sim.Expert`` in
``sim.make_env(cfg, perturb)``; episode ``i`` uses seed ``S + i`` and is written to
``episode_{i:06d}.npz``, plus ``manifest.json`` (format: :mod:`leapbot_lite.data.episodes`).
Every episode is stored, successful or not, so a dataset is a pure function of
``(cfg, N, S, perturb)``; consumers choose (``WindowDataset`` uses the successful ones).

Resume and refusals: docs/episode_format.md. An episode is kept when the manifest lists it with
its seed and SHA-256, or when the whole file reads back as an episode of the expected seed,
perturbation and model (then adopted into the manifest); every other one is regenerated. A
directory generated with other settings, a bad manifest, an ``out_dir`` that is a file, and
(``foreign_ok=False``) a directory holding other files are refused with an
:class:`~leapbot_lite.data.episodes.EpisodeError` before anything is written.

Pool workers (``workers > 1``) die with the process that started them, even when it is killed.
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import multiprocessing
import os
import re
import signal
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from leapbot_lite.config import check, config_to_dict, diff_configs
from leapbot_lite.data.episodes import (IMAGE_KEYS, MANIFEST, EpisodeError, episode_filename,
                                        new_manifest, read_episode, read_manifest, write_episode,
                                        write_manifest)
from leapbot_lite.io import file_sha256
from leapbot_lite.progress import progress as progress_bar

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Backend:
    """Where episodes come from: ``make_env(cfg, perturb=...)``, ``make_agent(env)`` and
    ``rollout(env, agent, seed)`` (the ``leapbot_lite.sim`` contract). Tests swap in a synthetic
    one (``tests/data_synthetic.py``)."""

    make_env: Callable[..., Any]
    make_agent: Callable[[Any], Any]
    rollout: Callable[..., dict]


def sim_backend() -> Backend:
    """The real world: ``sim.make_env``, ``sim.Expert``, ``sim.rollout`` (imports MuJoCo)."""
    from leapbot_lite.sim import Expert, make_env, rollout

    return Backend(make_env=make_env, make_agent=Expert, rollout=rollout)


def _entry(index: int, ep_meta: dict, file_info: dict) -> dict:
    return {
        "index": index,
        "file": episode_filename(index),
        "seed": int(ep_meta["seed"]),
        "steps": int(ep_meta["steps"]),
        "success": bool(ep_meta["success"]),
        "failure_reason": ep_meta.get("failure_reason"),
        "instruction": ep_meta["instruction"],
        **file_info,
    }


def _existing(
    out: Path, entry: dict | None, index: int, seed: int, perturbation: dict, signature: str
) -> dict | None:
    """The manifest entry of episode ``index`` (``entry``: the listed one) if its file on disk
    is complete, else None."""
    path = out / episode_filename(index)
    if not path.is_file():
        return None
    if entry is not None and entry.get("seed") == seed and entry.get("sha256") == file_sha256(path):
        return entry
    try:  # written but not yet recorded (killed before the manifest update), or altered:
        ep = read_episode(path)  # a full read: every member decompresses with a good CRC
    except EpisodeError as e:
        log.warning("regenerating %s: %s", path.name, e)
        return None
    meta = ep["meta"]
    if (
        meta["seed"] != seed
        or meta["model_signature"] != signature
        or meta.get("perturb_request", {}) != perturbation
    ):
        log.warning("regenerating %s: it was written with other settings", path.name)
        return None
    return _entry(index, meta, {"bytes": path.stat().st_size, "sha256": file_sha256(path)})


# what a dataset directory may hold: episodes, the manifest and their writers' temporary files
_DATASET_FILE = re.compile(r"(episode_\d{6}\.npz|manifest\.json)")
_TEMP_FILE = re.compile(r"\.(episode_\d{6}\.npz|manifest\.json)\.[^/]+\.tmp")


def check_out_dir(out: str | Path, foreign_ok: bool = False) -> None:
    """Refuse ``out`` (:class:`EpisodeError`, one line naming it) when it is a file, or a
    directory holding anything but episodes, a manifest and their temporary files (unless
    ``foreign_ok``: the episodes are then written beside those files, which stay untouched).
    A directory with a ``manifest.json`` is a dataset: its settings are checked when it is
    read. Reads only."""
    out = Path(out)
    for p in (out, *out.parents):
        if p.exists() and not p.is_dir():
            raise EpisodeError(f"--out {out}: expected a directory, but {p} is a file")
    if not out.is_dir() or foreign_ok or (out / MANIFEST).exists():
        return
    names = sorted(
        p.name for p in out.iterdir()
        if not (_DATASET_FILE.fullmatch(p.name) or _TEMP_FILE.fullmatch(p.name)) or p.is_dir()
    )
    if names:
        shown = ", ".join(names[:5]) + (f" and {len(names) - 5} more" if len(names) > 5 else "")
        raise EpisodeError(
            f"--out {out}: expected an empty directory or an episode dataset (manifest.json), "
            f"got a directory holding {shown}; use another --out, or --force to write the "
            f"episodes beside these files"
        )


def _remove_temp_files(out: Path) -> None:
    """Temporary files of a killed writer (the caller is the only writer: it holds the lock)."""
    for p in out.iterdir():
        if _TEMP_FILE.fullmatch(p.name) and p.is_file():
            log.info("removing %s (left by an interrupted run)", p.name)
            p.unlink()


_W: dict = {}  # per-process worker state: env, agent, settings


_PR_SET_PDEATHSIG = 1  # linux/prctl.h


def _die_with_parent() -> None:
    """End this worker process when its parent dies (even by SIGKILL): ``prctl(PR_SET_PDEATHSIG,
    SIGKILL)`` on Linux, else a daemon thread that polls the parent's pid."""
    parent = multiprocessing.parent_process()
    ppid = parent.pid if parent is not None else os.getppid()
    armed = False
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            libc = ctypes.CDLL(None, use_errno=True)
            armed = libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) == 0
    if os.getppid() != ppid:  # the parent died before the signal was armed
        os._exit(1)
    if armed:
        return

    def watch() -> None:
        while os.getppid() == ppid:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, name="die-with-parent", daemon=True).start()


def _worker_init(backend: Backend, cfg: Any, settings: dict, env: Any = None,
                 agent: Any = None) -> None:
    """``settings``: perturbation, signature, out, noise; a pool process builds its own env."""
    if env is None:  # a pool process
        _die_with_parent()
        env = backend.make_env(cfg, perturb=settings["perturbation"] or None)
        agent = backend.make_agent(env)
    _W.update(settings, backend=backend, env=env, agent=agent)


def _worker_episode(job: tuple[int, int]) -> tuple[int, dict]:
    """Roll out episode ``index`` (seed ``seed``) and write its file; returns its entry."""
    index, seed = job
    env, perturbation, signature = _W["env"], _W["perturbation"], _W["signature"]
    extra = {"noise": _W["noise"]} if _W.get("noise") is not None else {}
    ep = _W["backend"].rollout(env, _W["agent"], seed, **extra)
    # the env reports what it applied ("perturbation"); we also keep what was asked for
    meta = {"perturbation": perturbation, **ep["meta"], "perturb_request": perturbation}
    if meta.get("model_signature") != signature:
        raise EpisodeError(
            f"rollout of seed {seed}: model_signature "
            f"{meta.get('model_signature')!r} != {signature!r}"
        )
    info = write_episode(_W["out"] / episode_filename(index), {**ep, "meta": meta})
    return index, _entry(index, {**meta, "steps": len(ep["actions"])}, info)


def generate_demos(
    out_dir: str | Path,
    cfg: Any,
    episodes: int,
    seed: int = 0,
    perturb: dict[str, float] | None = None,
    progress: bool = True,
    backend: Backend | None = None,
    workers: int = 1,
    action_noise: dict | None = None,
    foreign_ok: bool = True,
) -> dict:
    """Write ``episodes`` expert episodes (seeds ``seed..seed+episodes-1``) into ``out_dir``.

    ``cfg``: the world config (``sim.WorldConfig``); ``perturb``: axis -> severity in [0, 1],
    applied to every episode. The caller must be the only writer of ``out_dir`` (``leapbot
    demos`` and ``ensure`` hold its stage lock). ``workers > 1``: that many rollout processes
    (same bytes). ``action_noise``: fields of :class:`~leapbot_lite.sim.dart.ActionNoise`
    (``None`` = clean). Returns a JSON-able summary (counts, ``failure_reasons``, ``frames``,
    ``frames_per_s`` of this call or null, ``bytes``, ``model_signature``, ``out``, ...).
    """
    check(isinstance(episodes, int) and episodes >= 1, "episodes", "an int >= 1", episodes)
    check(isinstance(seed, int) and seed >= 0, "seed", "a non-negative int", seed)
    check(isinstance(workers, int) and workers >= 1, "workers", "an int >= 1", workers)
    perturbation = {str(k): float(v) for k, v in sorted((perturb or {}).items())}
    backend = backend or sim_backend()
    out = Path(out_dir)
    check_out_dir(out, foreign_ok)

    env = backend.make_env(cfg, perturb=perturbation or None)
    agent = backend.make_agent(env)
    signature = str(env.model_signature())
    generator = {"seed": seed, "perturbation": perturbation, "world": config_to_dict(cfg)}
    noise = None
    if action_noise:
        from leapbot_lite.config import apply_overrides
        from leapbot_lite.sim.dart import ActionNoise

        check(isinstance(action_noise, dict), "action_noise", "a dict of ActionNoise fields",
              action_noise)
        noise = apply_overrides(ActionNoise(), action_noise, "action_noise.")
        generator["action_noise"] = config_to_dict(noise)

    manifest = read_manifest(out) if (out / MANIFEST).exists() else None
    if manifest is not None:
        stored = config_to_dict(manifest.get("generator", {}))
        noise_rec = stored.get("action_noise")
        if isinstance(noise_rec, dict) and noise_rec.get("miss_p", 0) == 0:
            for name in ("miss_p", "miss_pan"):  # forced misses, since removed, were off
                noise_rec.pop(name, None)
        diffs = diff_configs(stored, config_to_dict(generator))
        if manifest.get("model_signature") != signature:
            diffs.append(f"model_signature: {manifest.get('model_signature')!r} != {signature!r}")
        if diffs:
            raise EpisodeError(
                f"{out / MANIFEST}: this directory was generated with other settings "
                f"(stored != requested): {'; '.join(diffs[:6])}. Use another --out "
                f"or delete the directory."
            )
    else:
        manifest = new_manifest(generator, signature)
    stored = {e["index"]: e for e in manifest["episodes"]}
    out.mkdir(parents=True, exist_ok=True)  # every check passed: nothing was written before
    _remove_temp_files(out)

    t0 = time.perf_counter()
    todo = []
    for i in range(episodes):  # keep finished episodes (adopt files the manifest missed)
        entry = _existing(out, stored.get(i), i, seed + i, perturbation, signature)
        if entry is None:
            todo.append(i)
        elif stored.get(i) != entry:
            stored[i] = entry
            write_manifest(out, {**manifest, "episodes": list(stored.values())})
    skipped = episodes - len(todo)
    bar = progress_bar(
        total=episodes, initial=skipped, desc=f"demos -> {out.name}", enable=progress, unit="ep"
    )
    settings = {"perturbation": perturbation, "signature": signature, "out": out, "noise": noise}
    if workers > 1 and len(todo) > 1:
        ctx = multiprocessing.get_context("spawn")  # fresh GL contexts, no forked MuJoCo state
        pool = ctx.Pool(
            min(workers, len(todo)), initializer=_worker_init, initargs=(backend, cfg, settings)
        )
        results = pool.imap_unordered(_worker_episode, [(i, seed + i) for i in todo])
    else:
        pool = None
        _worker_init(backend, cfg, settings, env, agent)
        results = (_worker_episode((i, seed + i)) for i in todo)
    try:
        for i, entry in results:
            stored[i] = entry
            write_manifest(out, {**manifest, "episodes": list(stored.values())})
            bar.update(1)
            ok = sum(e["success"] for e in stored.values())
            bar.set_postfix(success=f"{ok}/{len(stored)}")
    finally:
        bar.close()
        if pool is not None:
            pool.terminate()
            pool.join()
    seconds = time.perf_counter() - t0
    new_steps = sum(stored[i]["steps"] for i in todo)

    entries = [stored[i] for i in range(episodes)]
    extra = sorted(set(stored) - set(range(episodes)))
    if extra:
        log.info("%s also holds episodes %s from an earlier, longer run (kept)", out, extra)
    steps = sum(e["steps"] for e in entries)
    successes = sum(e["success"] for e in entries)
    reasons = Counter(e["failure_reason"] or "unknown" for e in entries if not e["success"])
    summary = {
        "episodes": episodes,
        "successes": successes,
        "success_rate": successes / episodes,
        "failure_reasons": dict(sorted(reasons.items())),
        "steps": steps,
        "frames": steps * len(IMAGE_KEYS),
        "generated": len(todo),
        "skipped": skipped,
        "seconds": round(seconds, 3),
        "frames_per_s": round(new_steps * len(IMAGE_KEYS) / seconds, 1) if todo else None,
        "bytes": sum(e["bytes"] for e in entries),
        "model_signature": signature,
        "seed": seed,
        "perturbation": perturbation,
        "out": str(out),
    }
    log.info("demos: %s", summary)
    return summary
