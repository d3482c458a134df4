"""``leapbot expert``: run the scripted expert for N episodes and report its success rate.

    leapbot expert --episodes 100 --seed 0 [--perturb AXIS=LEVEL ...] [--scale toy] --json

Ends (with ``--json``) with one JSON line: ``success_rate``, ``episodes``, ``failure_reasons``
(counts), ``mean_length`` (control steps), ``wall_s``, ``perturbation``, ``scale``.
"""

from __future__ import annotations

import argparse
import collections
import logging
import time

from leapbot_lite.config import check, get_scale

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0, help="first episode seed")
    parser.add_argument("--perturb", action="append", default=[], metavar="AXIS=LEVEL",
                        help="perturbation axis and severity in [0, 1] (repeatable)")
    parser.add_argument("--scale", default=None,
                        help="toy | small | paper (default $LEAPBOT_SCALE)")
    parser.add_argument("--json", action="store_true", help="end with one JSON line")


def evaluate_expert(episodes: int, seed: int = 0, perturb: dict | None = None,
                    scale: str | None = None, progress: bool = True) -> dict:
    """Success statistics of :class:`~leapbot_lite.sim.expert.Expert` over ``episodes`` seeds."""
    from leapbot_lite.progress import progress as bar
    from leapbot_lite.sim.expert import Expert, rollout
    from leapbot_lite.sim.task import WorldConfig, make_env

    check(isinstance(episodes, int) and episodes >= 1, "--episodes", "a positive int", episodes)
    check(isinstance(seed, int) and seed >= 0, "--seed", "a non-negative int", seed)
    scale = get_scale(scale)
    env = make_env(WorldConfig.preset(scale), perturb)
    expert = Expert(env)
    reasons, lengths, wins = collections.Counter(), [], 0
    t0 = time.perf_counter()
    with bar(total=episodes, desc="expert", enable=progress) as pbar:
        for s in range(seed, seed + episodes):
            meta = rollout(env, expert, s, record=False)["meta"]
            wins += meta["success"]
            if not meta["success"]:
                reasons[meta["failure_reason"]] += 1
            lengths.append(meta["steps"])
            pbar.update(1)
            pbar.set_postfix(success=f"{wins / len(lengths):.2f}")
    return {"success_rate": wins / episodes, "episodes": episodes,
            "failure_reasons": dict(reasons), "mean_length": sum(lengths) / episodes,
            "wall_s": round(time.perf_counter() - t0, 2), "perturbation": dict(env.perturb),
            "scale": scale, "seed": seed}


def run(args: argparse.Namespace) -> int:
    from leapbot_lite.cli import print_result
    from leapbot_lite.sim.perturbations import parse_perturb

    result = evaluate_expert(args.episodes, args.seed, parse_perturb(args.perturb), args.scale)
    print_result(result, args.json)
    return 0
