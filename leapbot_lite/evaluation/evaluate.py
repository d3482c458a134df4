"""Closed-loop evaluation: success rate with a 95% Wilson interval, episode length, failures.

Evaluation episode ``i`` uses the scene seed ``EVAL_SEED_OFFSET + seed + i``; demonstrations use
seeds below ``EVAL_SEED_OFFSET``, so a policy is never judged on a scene it was trained on.
The first ``save`` rollouts are written in the episode format (``leapbot view DIR`` plays them,
with the predicted tool paths of a learned policy in ``agent_info``).
"""

from __future__ import annotations

import time
from collections import Counter
from pathlib import Path
from typing import Callable

import numpy as np

from leapbot_lite.config import EVAL_SEED_OFFSET, check
from leapbot_lite.evaluation.stats import wilson_interval
from leapbot_lite.progress import progress


def eval_seeds(seed: int, episodes: int) -> list[int]:
    """Scene seeds of an evaluation: disjoint from every demonstration seed."""
    check(isinstance(seed, int) and seed >= 0, "seed", "a non-negative int", seed)
    check(seed + episodes <= EVAL_SEED_OFFSET, "seed + episodes", f"<= {EVAL_SEED_OFFSET}",
          seed + episodes)
    return [EVAL_SEED_OFFSET + seed + i for i in range(episodes)]


def check_out_dir(path, field: str) -> Path:
    """``path`` as a directory to write into: refused (``ConfigError`` naming ``field``) when
    it, or the first of its parents that exists, is not a directory."""
    path = Path(path)
    check(not path.exists() or path.is_dir(), field, "a directory (or a new path)",
          f"{path}: an existing file")
    parent = next((p for p in path.parents if p.exists()), None)
    check(parent is None or parent.is_dir(), field, "a path below a directory",
          f"{path}: {parent} is a file")
    return path


def check_kind_dir(path, field: str, kind: str, what: str) -> Path:
    """``path`` to write episodes into: new, empty, or ``what`` (a ``manifest.json`` whose
    generator is of ``kind``, which is overwritten); anything else is refused."""
    import json

    path = check_out_dir(path, field)
    if path.is_dir() and any(path.iterdir()):
        try:
            found = json.loads((path / "manifest.json").read_text())["generator"]["kind"]
        except (OSError, ValueError, KeyError, TypeError):
            found = None
        check(found == kind, field, f"a new or empty directory, or {what}",
              f"{path}: a non-empty directory of other files")
    return path


def check_rollout_dir(path, field: str = "save_dir") -> Path:
    """``path`` for saved rollouts (:func:`check_kind_dir`, kind ``evaluation``)."""
    return check_kind_dir(path, field, "evaluation", "the rollouts of an earlier evaluation")


def read_policy_record(policy_dir) -> dict:
    """``POLICY_DIR/policy.json`` as a dict (``ConfigError`` naming the path if it is not one)."""
    from leapbot_lite.io import read_json

    path = Path(policy_dir) / "policy.json"
    check(Path(policy_dir).is_dir(), "--checkpoint", "a policy artifact directory or 'expert'",
          f"{policy_dir}: no such directory")
    check(path.is_file(), "--checkpoint", "a policy artifact directory (with policy.json)",
          f"{policy_dir}: no policy.json")
    rec = read_json(path, "a JSON policy record")
    check(isinstance(rec, dict), str(path), "a JSON object", type(rec).__name__)
    return rec


def check_policy_format(policy_dir) -> None:
    """Refuse a policy record of another ``format_version`` than ``policy.stages.POLICY_FORMAT``."""
    from leapbot_lite.policy.stages import POLICY_FORMAT

    version = read_policy_record(policy_dir).get("format_version")
    check(version == POLICY_FORMAT, f"{policy_dir}/policy.json format_version", POLICY_FORMAT,
          version)


def save_episode(directory: Path, manifest: dict, i: int, ep: dict) -> Path:
    """Write ``ep`` as episode ``i`` of ``directory``, then ``manifest`` with its entry (both
    atomic); returns the episode file."""
    from leapbot_lite.data.demos import _entry
    from leapbot_lite.data.episodes import episode_filename, write_episode, write_manifest

    path = directory / episode_filename(i)
    info = write_episode(path, ep)
    manifest["episodes"].append(_entry(i, ep["meta"], info))
    write_manifest(directory, manifest)
    return path


def policy_world(policy_dir):
    """The world a policy is evaluated in: the ``world`` its ``policy.json`` records, else the
    ``WorldConfig`` its demos were generated with (``policy.json`` -> latents -> demos)."""
    from leapbot_lite.config import config_from_dict
    from leapbot_lite.data.stages import recorded_world
    from leapbot_lite.sim import WorldConfig

    rec = read_policy_record(policy_dir)
    if isinstance(rec.get("world"), dict):
        return config_from_dict(WorldConfig, rec["world"], "world.")
    demos = rec.get("latents", {}).get("sources", {}).get("demos", {}).get("path")
    check(bool(demos) and (Path(demos) / "manifest.json").exists(),
          f"{Path(policy_dir) / 'policy.json'} world",
          "a recorded world, or the demos it was trained on", f"neither ({demos} is gone)")
    return recorded_world(demos)


def evaluate(make_agent: Callable, world_cfg=None, episodes: int = 20, seed: int = 0,
             perturb: dict | None = None, save_dir: str | Path | None = None, save: int = 4,
             progress_bar: bool = True, desc: str = "eval", workers: int = 1,
             pool=None) -> dict:
    """Roll out ``make_agent(env)`` on ``episodes`` held-out scenes; return the figures
    (JSON-able: ``success_rate``, ``ci95`` (Wilson), ``mean_length``, ``failure_reasons``, ...).

    ``workers > 1`` rolls them out in that many processes, or in ``pool`` (a
    ``workers.RolloutPool`` of this agent and world); the figures do not depend on either.
    """
    from leapbot_lite.data.episodes import new_manifest
    from leapbot_lite.evaluation.workers import AgentFactory, RolloutPool
    from leapbot_lite.sim import make_env

    check(isinstance(episodes, int) and episodes >= 1, "episodes", "a positive int", episodes)
    seeds = eval_seeds(seed, episodes)
    manifest = None
    if save_dir is not None and save > 0:
        save_dir = check_rollout_dir(save_dir)
        signature = make_env(world_cfg, perturb=perturb or {}).model_signature()
        manifest = new_manifest({"kind": "evaluation", "seed": seed, "perturbation": perturb or {}},
                                signature)
    own = pool is None
    pool = RolloutPool(make_agent, world_cfg, workers) if own else pool
    per_episode, steps, t0 = [], 0, time.perf_counter()
    bar = progress(total=episodes, desc=desc, enable=progress_bar)
    try:
        for i, ep in pool.run(seeds, perturb, record=save if manifest is not None else 0):
            meta = ep["meta"]
            steps += meta["steps"]
            per_episode.append({"seed": seeds[i], "success": meta["success"],
                                "steps": meta["steps"], "failure_reason": meta["failure_reason"],
                                "instruction": meta["instruction"]})
            if manifest is not None and i < save:
                save_episode(save_dir, manifest, i, ep)
            bar.update(1)
            bar.set_postfix(success=f"{np.mean([e['success'] for e in per_episode]):.2f}")
    finally:
        bar.close()
        if own:
            pool.close()
    wall = time.perf_counter() - t0
    n_ok = sum(e["success"] for e in per_episode)
    lo, hi = wilson_interval(n_ok, episodes)
    agent = make_agent(None) if isinstance(make_agent, AgentFactory) else pool.agent(perturb)
    return {
        "episodes": episodes,
        "successes": n_ok,
        "success_rate": n_ok / episodes,
        "ci95": [round(lo, 4), round(hi, 4)],
        "mean_length": float(np.mean([e["steps"] for e in per_episode])),
        "failure_reasons": dict(Counter(e["failure_reason"] for e in per_episode
                                        if not e["success"])),
        "perturbation": perturb or {},
        "seeds": [seeds[0], seeds[-1]],
        "wall_s": round(wall, 2),
        "steps_per_s": round(steps / max(wall, 1e-9), 1),
        "per_episode": per_episode,
        "saved": str(save_dir) if manifest is not None else None,
        **({"agent": agent.settings()} if hasattr(agent, "settings") else {}),
    }
