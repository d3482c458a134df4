"""``leapbot bench NAME``: benchmarks measured against a baseline in the same run; each is a
function ``(args) -> dict`` named in ``BENCHES``."""

from __future__ import annotations

import argparse
import importlib

# name -> "module:function"
BENCHES: dict[str, str] = {
    "render": "leapbot_lite.sim.bench_render:bench_render",
    "jepa": "leapbot_lite.jepa.bench:bench_features",
    "inference": "leapbot_lite.mot.bench:bench_inference",
    "viewer": "leapbot_lite.viewer.bench:bench_viewer",
    "play": "leapbot_lite.viewer.cli_play:bench_play",
    "train-throughput": "leapbot_lite.policy.bench:bench_train_throughput",
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("name", choices=sorted(BENCHES))
    parser.add_argument("--scale", default=None, help="toy | small | paper (default $LEAPBOT_SCALE)")
    parser.add_argument("--seconds", type=float, default=None, help="time budget per measurement")
    parser.add_argument("--latents", default=None,
                        help="train-throughput: a latents artifact (default: synthetic small latents)")
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                        help="train-throughput: override a policy config field (repeatable, "
                             "e.g. mot.patch=[4,4], train.batch_size=64)")
    parser.add_argument("--json", action="store_true", help="end with one JSON line")


def run(args: argparse.Namespace) -> int:
    from leapbot_lite.cli import print_result
    from leapbot_lite.config import check, get_scale, parse_assignments

    scale = get_scale(args.scale)  # a bad --scale or --set is refused before any benchmark
    args.overrides = parse_assignments(getattr(args, "set", None) or [])
    if args.overrides:
        check(args.name == "train-throughput", "--set", "only with train-throughput",
              args.name)
        from leapbot_lite.policy.model import PolicyConfig

        PolicyConfig.preset(scale if scale != "paper" else "small", **args.overrides)
    check(args.seconds is None or args.seconds > 0, "--seconds", "a number > 0", args.seconds)
    module, func = BENCHES[args.name].split(":")
    print_result(getattr(importlib.import_module(module), func)(args), args.json)
    return 0
