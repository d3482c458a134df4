"""``leapbot play [--checkpoint DIR | --scale S] [--port P] [--host H] [--save DIR]
[--autoplay] [--json]``: the world and a policy live in viser (``viewer/play.py``).

Without ``--checkpoint`` the pipeline's ``policy`` of ``--scale`` is used, trained first if
missing; the world is the one the policy's demos were generated in. Every value is checked
before anything is loaded or built. ``leapbot bench play`` (:func:`bench_play`) times the loop.
"""

from __future__ import annotations

import argparse
import json
import logging

from leapbot_lite.config import check, get_scale
from leapbot_lite.viewer.cli_view import (add_server_arguments, check_port, warn_exposed,
                                          warn_port_moved)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoint", default=None, help="policy artifact directory, or "
                        "'expert' (default: the pipeline's policy of --scale)")
    parser.add_argument("--scale", default=None, help="toy | small | paper (default "
                        "$LEAPBOT_SCALE): the pipeline policy used without --checkpoint")
    parser.add_argument("--pretrained", default=None, metavar="NAME",
                        help="the shipped weights pretrained/NAME (e.g. small)")
    add_server_arguments(parser)
    parser.add_argument("--seed", type=int, default=0, help="scene seed of the first episode")
    parser.add_argument("--save", default=None, metavar="DIR",
                        help="write every finished episode to DIR (episode format)")
    parser.add_argument("--autoplay", action="store_true",
                        help="start playing the first episode at once (default: paused)")
    parser.add_argument("--json", action="store_true", help="print one JSON line (the URL)")


def check_args(args: argparse.Namespace) -> None:
    """Refuse bad values before a policy is loaded, built or a server started."""
    from leapbot_lite.viewer.play import check_play_dir
    from leapbot_lite.viewer.player import check_bindable

    check_port(args.port)
    check(args.seed >= 0, "--seed", "an int >= 0", args.seed)
    get_scale(args.scale)
    if getattr(args, "pretrained", None) is not None:
        from leapbot_lite.evaluation.cli_eval import resolve_pretrained

        resolve_pretrained(args)
    if args.checkpoint not in (None, "expert"):
        from leapbot_lite.evaluation.evaluate import check_policy_format

        check_policy_format(args.checkpoint)
    if args.save is not None:
        check_play_dir(args.save)
    check_bindable(args.host, args.port, field="--host")


def load(checkpoint: str | None, scale: str | None):
    """``(env, agent, trained instructions or None)`` for a checkpoint or the pipeline's."""
    from leapbot_lite.evaluation.cli_eval import make_agent_factory
    from leapbot_lite.evaluation.evaluate import policy_world, read_policy_record
    from leapbot_lite.sim import WorldConfig, make_env

    if checkpoint is None:
        from leapbot_lite.engine.pipeline import ensure

        checkpoint = str(ensure("policy", get_scale(scale)))
    if checkpoint == "expert":
        env = make_env(WorldConfig.preset(get_scale(scale)))
        return env, make_agent_factory("expert")(env), None
    env = make_env(policy_world(checkpoint))
    seen = read_policy_record(checkpoint).get("latents", {}).get("instructions")
    return env, make_agent_factory(checkpoint)(env), seen


def make_server(args: argparse.Namespace):
    from leapbot_lite.pretrained import decoder_beside
    from leapbot_lite.viewer.play import PlayServer, RolloutSaver

    env, agent, seen = load(args.checkpoint, args.scale)
    saver = RolloutSaver(args.save, env.model_signature()) if args.save else None
    decoder = None
    if args.checkpoint not in (None, "expert") and decoder_beside(args.checkpoint) is not None:
        from leapbot_lite.policy.decoder import load_decoder

        decoder = load_decoder(decoder_beside(args.checkpoint))
    return PlayServer(env, agent, host=args.host, port=args.port, seed=args.seed,
                      seen_instructions=seen, saver=saver, decoder=decoder)


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.WARNING)
    check_args(args)
    warn_exposed("play", args.host)
    play = make_server(args)
    warn_port_moved("play", args.port, play.port)
    if args.json:
        print(json.dumps({"url": play.url, "port": play.port, "save": args.save}), flush=True)
    else:
        print(f"leapbot play: {play.url}  (Ctrl-C to stop)", flush=True)
    if args.autoplay:
        play.request(lambda: play.set_running(True))
    play.serve()
    return 0


def bench_play(args) -> dict:
    """Steps per second of the live loop (policy, world, scene updates; no browser) and the
    fraction of steps that missed the control deadline, over ``STEPS`` steps at the control
    rate, episodes following one another; baseline: the same loop unpaced (its capacity)."""
    import time

    import numpy as np

    from leapbot_lite.pretrained import bundle_dir, policy_of

    steps = max(100, int(10 * (args.seconds or 12)))
    scale = get_scale(args.scale)
    # the shipped weights of this scale when there are some, else the pipeline's policy
    shipped = bundle_dir(scale) if (bundle_dir(scale) / "manifest.json").is_file() else None
    ns = argparse.Namespace(checkpoint=None if shipped is None else str(policy_of(shipped)),
                            scale=args.scale, host="127.0.0.1", port=0, seed=0, save=None)
    play = make_server(ns)
    try:
        play.auto_reset = True
        play.request(lambda: play.set_running(True))   # after the first episode's reset
        out = {"scale": scale, "control_hz": play.hz,
               "policy": f"pretrained/{scale}" if shipped else "pipeline"}
        for name, paced in (("unpaced", False), ("paced", True)):
            play.stats = {"steps": 0, "late": 0, "step_s": []}
            t0 = time.perf_counter()
            play.run_loop(max_steps=steps, paced=paced)
            wall = time.perf_counter() - t0
            ms = 1e3 * np.asarray(play.stats["step_s"])
            out[name] = {"steps": play.stats["steps"],
                         "steps_per_s": round(play.stats["steps"] / wall, 2),
                         "missed_fraction": round(play.stats["late"] / play.stats["steps"], 3),
                         "step_ms_median": round(float(np.median(ms)), 1),
                         "step_ms_p95": round(float(np.percentile(ms, 95)), 1),
                         "step_ms_max": round(float(ms.max()), 1)}
        out["steps_per_s"] = out["paced"]["steps_per_s"]
        out["missed_fraction"] = out["paced"]["missed_fraction"]
        out["chunk_every"] = int(getattr(play.session.agent, "execute", 1))
    finally:
        play.stop()
    return out
