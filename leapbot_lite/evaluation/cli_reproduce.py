"""``leapbot reproduce --scale toy|small --out DIR [--ablations [V1,V2,...]]
[--set STAGE.FIELD=VALUE ...] [--json]``.

``--set`` takes the dotted field paths of ``leapbot train`` prefixed with the stage
(``--set policy.train.lr=3e-4``, ``--set isae.model.lambda_iso=0``), for every variant; all
configs are resolved before anything runs.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from leapbot_lite.evaluation.reproduce import VARIANTS

    parser.add_argument("--scale", default=None, help="toy | small (default $LEAPBOT_SCALE)")
    parser.add_argument("--out", default=None, help="output directory (default runs/<scale>)")
    parser.add_argument("--ablations", nargs="?", const="all", default=None, metavar="V1,V2",
                        help="also train and evaluate ablation variants: all (default; hours at "
                             "small) or a comma list of " + ", ".join(v for v in VARIANTS
                                                                       if v != "full"))
    parser.add_argument("--episodes", type=int, default=None, help="override clean episodes")
    parser.add_argument("--set", dest="sets", action="append", default=[],
                        metavar="STAGE.FIELD=VALUE",
                        help="override a stage config field (repeatable), e.g. "
                             "policy.train.lr=3e-4")
    parser.add_argument("--force", action="store_true",
                        help="start a fresh record in an OUT whose results.json has other "
                             "settings (the old one is kept as results.previous.json)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.add_argument("--json", action="store_true", help="end with one JSON summary line")


def run(args: argparse.Namespace) -> int:
    import dataclasses

    from leapbot_lite.config import check, get_scale
    from leapbot_lite.evaluation.evaluate import check_out_dir
    from leapbot_lite.evaluation.reproduce import (ReproduceConfig, ablation_variants,
                                                   check_results_file, parse_stage_sets,
                                                   reproduce, results_header)

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    scale = get_scale(args.scale)
    check(scale in ("toy", "small"), "--scale", "toy or small (paper is meta-device only)", scale)
    cfg = ReproduceConfig.preset(scale)
    if args.episodes is not None:
        check(args.episodes >= 1, "--episodes", "an int >= 1", args.episodes)
        cfg = dataclasses.replace(cfg, episodes=args.episodes)
    out = args.out or f"runs/{scale}"
    ablations = args.ablations
    if ablations not in (None, "all"):
        ablations = [v.strip() for v in ablations.split(",") if v.strip()]
        check(bool(ablations), "--ablations", "all or a comma list of variants", args.ablations)
    ablation_variants(ablations)   # unknown names are refused before any stage is built
    overrides = parse_stage_sets(args.sets)  # resolved (and a bad value refused) by reproduce
    check_out_dir(out, "--out")
    check_results_file(out, results_header(scale, cfg, overrides), args.force)
    r = reproduce(scale, out, ablations=ablations, cfg=cfg, force=args.force,
                  overrides=overrides, progress=not args.no_progress)
    full = r["evaluations"]["full/clean"]
    summary = {"scale": scale, "out": out, "success_rate": full["success_rate"],
               "ci95": full["ci95"], "episodes": full["episodes"], "wall_s": r["wall_s"],
               "results": f"{out}/results.json"}
    print(json.dumps(summary) if args.json else
          f"full model success {full['success_rate']:.3f} {full['ci95']} -> {out}/results.json")
    if scale == "toy" and not args.json:
        print("toy scale checks that every stage runs; its policy is too small to succeed. "
              "The trained small weights: leapbot eval --pretrained small --episodes 100",
              file=sys.stderr)
    return 0
