"""``leapbot eval --checkpoint C --episodes N --seed S [--perturb AXIS=LEVEL ...] --json``.

``C`` is a ``policy`` artifact directory, or ``expert`` to evaluate the scripted expert with the
same code (a reference row for every table).
"""

from __future__ import annotations

import argparse
import json
import logging

from leapbot_lite.config import check, get_scale


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoint", default=None,
                        help="policy artifact directory (stage 'policy'), or 'expert'")
    parser.add_argument("--pretrained", default=None, metavar="NAME",
                        help="the shipped weights pretrained/NAME (e.g. small) instead")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0, help="evaluation seed (scene seeds "
                        "start at 1e6 + seed, never overlapping the demonstrations)")
    parser.add_argument("--perturb", action="append", metavar="AXIS=LEVEL",
                        help="camera|robot|language|lighting|background|noise|layout = 0..1")
    parser.add_argument("--scale", default=None, help="world preset for 'expert' (default "
                        "$LEAPBOT_SCALE); a policy is evaluated in the world of its demos")
    parser.add_argument("--execute", type=int, default=None, help="R: actions executed per chunk")
    parser.add_argument("--euler-steps", type=int, default=None)
    parser.add_argument("--temperature", type=float, default=None, help="the flow starts from "
                        "T * noise (default: the policy preset's; 0 at toy/small, 1 = paper)")
    parser.add_argument("--sampler", default="cached", help="cached (the static semantic "
                        "cache, default) | joint (both streams denoised at every Euler step)")
    parser.add_argument("--save", default=None, help="directory for the first rollouts (viewer)")
    parser.add_argument("--save-episodes", type=int, default=4)
    parser.add_argument("--workers", type=int, default=None,
                        help="rollout processes (default $LEAPBOT_EVAL_WORKERS or min(2, CPUs); "
                             "the results do not depend on it)")
    parser.add_argument("--json", action="store_true")


def make_agent_factory(checkpoint: str, execute=None, euler_steps=None, seed: int = 0,
                       temperature: float | None = None, sampler: str = "cached"):
    """A picklable ``make_agent(env)`` for :func:`evaluate`: the ``Expert`` class, or a
    ``workers.AgentFactory`` (loads the policy once per process; every call returns that one
    agent)."""
    if checkpoint == "expert":
        from leapbot_lite.sim import Expert

        return Expert
    from leapbot_lite.evaluation.workers import AgentFactory

    return AgentFactory(str(checkpoint), execute, euler_steps, seed, temperature, sampler)


def resolve_pretrained(args: argparse.Namespace) -> None:
    """``--pretrained NAME`` -> ``args.checkpoint`` = the policy of the verified bundle
    ``pretrained/NAME``; exactly one of the two must be given."""
    pretrained = getattr(args, "pretrained", None)
    check((args.checkpoint is None) != (pretrained is None), "--checkpoint / --pretrained",
          "exactly one of them", f"--checkpoint {args.checkpoint}, --pretrained {pretrained}")
    if pretrained is not None:
        from leapbot_lite.pretrained import bundle_dir, policy_of

        args.checkpoint = str(policy_of(bundle_dir(pretrained)))
        args.pretrained = None


def check_args(args: argparse.Namespace) -> None:
    """Refuse bad values before any model is loaded or episode run."""
    from leapbot_lite.evaluation.evaluate import (check_policy_format, check_rollout_dir,
                                                  eval_seeds)

    resolve_pretrained(args)

    check(args.episodes >= 1, "--episodes", "an int >= 1", args.episodes)
    check(args.seed >= 0, "--seed", "an int >= 0", args.seed)
    eval_seeds(args.seed, args.episodes)
    check(args.execute is None or args.execute >= 1, "--execute", "an int >= 1", args.execute)
    check(args.euler_steps is None or args.euler_steps >= 1, "--euler-steps", "an int >= 1",
          args.euler_steps)
    check(args.temperature is None or args.temperature >= 0, "--temperature", "a number >= 0",
          args.temperature)
    from leapbot_lite.policy.model import SAMPLERS

    check(args.sampler in SAMPLERS, "--sampler", f"one of {SAMPLERS}", args.sampler)
    check(args.save_episodes >= 0, "--save-episodes", "an int >= 0", args.save_episodes)
    if getattr(args, "workers", None) is None:
        from leapbot_lite.evaluation.workers import default_workers

        args.workers = default_workers()
    check(args.workers >= 1, "--workers", "an int >= 1", args.workers)
    get_scale(args.scale)
    if args.save is not None:
        check_rollout_dir(args.save, "--save")
    if args.checkpoint != "expert":
        check_policy_format(args.checkpoint)


def run(args: argparse.Namespace) -> int:
    from leapbot_lite.evaluation.evaluate import evaluate, policy_world
    from leapbot_lite.sim.perturbations import parse_perturb
    from leapbot_lite.sim import WorldConfig

    logging.basicConfig(level=logging.WARNING)
    perturb = parse_perturb(args.perturb)
    check_args(args)
    factory = make_agent_factory(args.checkpoint, args.execute, args.euler_steps, args.seed,
                                 args.temperature, args.sampler)
    world = (WorldConfig.preset(get_scale(args.scale)) if args.checkpoint == "expert"
             else policy_world(args.checkpoint))
    res = evaluate(factory, world, args.episodes, args.seed, perturb, save_dir=args.save,
                   save=args.save_episodes, workers=args.workers)
    res["checkpoint"] = args.checkpoint
    if args.json:
        print(json.dumps(res))
    else:
        lo, hi = res["ci95"]
        print(f"success {res['success_rate']:.3f} [{lo:.3f}, {hi:.3f}] over {res['episodes']} "
              f"episodes; mean length {res['mean_length']:.1f}; failures {res['failure_reasons']}")
    return 0
