"""``leapbot reproduce --scale toy|small --out DIR [--ablations [V1,V2,...]] [--json]``."""

from __future__ import annotations

import argparse
import json
import logging


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scale", default=None, help="toy | small (default $LEAPBOT_SCALE)")
    parser.add_argument("--out", default=None, help="output directory (default runs/<scale>)")
    parser.add_argument("--ablations", nargs="?", const="all", default=None, metavar="V1,V2",
                        help="also train and evaluate ablation variants: all (default; hours at "
                             "small) or a comma list of no_semantic, no_future, no_sigreg, "
                             "base_jepa")
    parser.add_argument("--episodes", type=int, default=None, help="override clean episodes")
    parser.add_argument("--json", action="store_true", help="end with one JSON summary line")


def run(args: argparse.Namespace) -> int:
    from leapbot_lite.config import get_scale
    from leapbot_lite.evaluation.reproduce import ReproduceConfig, reproduce

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    scale = get_scale(args.scale)
    cfg = ReproduceConfig.preset(scale)
    if args.episodes:
        cfg.episodes = args.episodes
    out = args.out or f"runs/{scale}"
    ablations = args.ablations
    if ablations not in (None, "all"):
        ablations = [v.strip() for v in ablations.split(",") if v.strip()]
    r = reproduce(scale, out, ablations=ablations, cfg=cfg)
    full = r["evaluations"]["full/clean"]
    summary = {"scale": scale, "out": out, "success_rate": full["success_rate"],
               "ci95": full["ci95"], "episodes": full["episodes"], "wall_s": r["wall_s"],
               "results": f"{out}/results.json"}
    print(json.dumps(summary) if args.json else
          f"full model success {full['success_rate']:.3f} {full['ci95']} -> {out}/results.json")
    return 0
