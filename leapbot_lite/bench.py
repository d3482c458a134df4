"""``leapbot bench NAME``: benchmarks measured against a baseline in the same run; each is a
function ``(args) -> dict`` named in ``BENCHES``."""

from __future__ import annotations

import argparse
import contextlib
import importlib
import time

from leapbot_lite.config import check, get_scale, parse_assignments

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
    parser.add_argument("--scale", default=None,
                        help="toy | small | paper (default $LEAPBOT_SCALE)")
    parser.add_argument("--seconds", type=float, default=None, help="time budget per measurement")
    parser.add_argument("--latents", default=None, help="train-throughput: a latents artifact "
                        "(default: synthetic small latents)")
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                        help="train-throughput: override a policy config field (repeatable, "
                             "e.g. mot.patch=[4,4], train.batch_size=64)")
    parser.add_argument("--json", action="store_true", help="end with one JSON line")


def run(args: argparse.Namespace) -> int:
    from leapbot_lite.cli import print_result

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


def timed_scale(args) -> str:
    """The scale of a timed run (``args.scale``, default ``$LEAPBOT_SCALE``): toy or small."""
    scale = get_scale(getattr(args, "scale", None))
    check(scale != "paper", "scale", "toy or small for a timed run (the paper preset is only "
          "instantiated on the meta device)", scale)
    return scale


@contextlib.contextmanager
def torch_threads(threads: int):
    """The block on ``threads`` torch intra-op threads; the previous count is restored."""
    import torch

    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


def timed_loop(fn, seconds: float, min_calls: int = 1) -> tuple[int, float, float]:
    """``fn(0)`` once untimed (warm-up), then ``fn(i)`` for i = 0, 1, ... until ``seconds`` have
    passed and ``min_calls`` calls were made: ``(calls, wall s, process CPU s)``."""
    fn(0)
    n, t0, c0 = 0, time.perf_counter(), time.process_time()
    while True:
        fn(n)
        n += 1
        dt = time.perf_counter() - t0
        if dt >= seconds and n >= min_calls:
            return n, dt, time.process_time() - c0
