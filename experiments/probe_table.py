"""Does Stage I LoRA improve the linear probes (paper Table ``tab:probe_ablation``)?

Builds (or reuses) the ``jepa`` and ``jepa-lora`` stages, probes both encoders with
:func:`leapbot_lite.jepa.probes.run_probes` and writes ``<out>.md`` and ``<out>.json``;
``--seeds`` trains both stages once per ``train.seed`` and reports the spread; ``--variant V``
builds both with the ``jepa`` / ``jepa-lora`` overrides of ``leapbot reproduce``'s variant ``V``
(e.g. ``sigreg_anchor``)::

    python -m experiments.probe_table --scale small --seeds 0,1,2 --out figures/probe_table_small
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from dataclasses import asdict
from pathlib import Path

import numpy as np

from leapbot_lite.config import check
from leapbot_lite.jepa.probes import TARGETS, ProbeConfig, format_table, run_probes


def anchor_overrides(variant: str | None) -> dict:
    """The ``jepa`` and ``jepa-lora`` overrides of a ``leapbot reproduce`` variant (``{}``)."""
    from leapbot_lite.evaluation.reproduce import VARIANTS, variant_overrides

    if variant is None:
        return {}
    check(variant in VARIANTS, "--variant", f"one of {sorted(VARIANTS)}", variant)
    over = variant_overrides(variant)
    return {k: over[k] for k in ("jepa", "jepa-lora") if k in over}


def seed_stages(scale: str, seed: int, show: bool, anchor: dict | None = None
                ) -> tuple[Path, Path]:
    """The ``jepa`` and ``jepa-lora`` artifacts trained with ``train.seed = seed`` (both), on
    top of ``anchor`` (:func:`anchor_overrides`)."""
    from leapbot_lite.engine.pipeline import ensure

    anchor = anchor or {}
    over = {k: {**anchor.get(k, {}), "train.seed": seed} for k in ("jepa", "jepa-lora")}
    return (ensure("jepa", scale, overrides=over, progress=show),
            ensure("jepa-lora", scale, overrides=over, progress=show))


def summarise_seeds(per_seed: dict) -> dict:
    """Mean and sample std over seeds of every probe MSE, rank and relative improvement."""
    def stats(values):
        v = np.asarray(values, dtype=float)
        return {"mean": float(v.mean()), "std": float(v.std(ddof=1)) if len(v) > 1 else 0.0,
                "min": float(v.min()), "max": float(v.max())}

    runs = list(per_seed.values())
    out = {}
    for enc in ("base", "adapted"):
        out[enc] = {k: stats([r[enc][k]["mse"] for r in runs]) for k in TARGETS}
        for rank in ("effective_rank", "effective_rank_mean_pool"):
            out[enc][rank] = stats([r[enc][rank] for r in runs])
    out["improvement"] = {k: stats([r["improvement"][k] for r in runs]) for k in TARGETS}
    out["adapted_better"] = {k: sum(r["improvement"][k] > 0 for r in runs) for k in TARGETS}
    return out


def format_seed_table(res: dict) -> str:
    """Markdown: per-seed MSEs, then mean +- std over seeds, base against Stage I."""
    seeds, summ = res["seeds"], res["summary"]
    head = ("| Encoder | seed | Act. | Dyn. | Prop. | eff. rank, 4x4 pool "
            "| eff. rank, mean pool |\n|---|---|---|---|---|---|---|")
    lines = [head]
    for name, enc in (("Base JEPA", "base"), ("+ Stage I LoRA", "adapted")):
        for s, r in seeds.items():
            mses = " | ".join(f"{r[enc][k]['mse']:.4f}" for k in TARGETS)
            lines.append(f"| {name} | {s} | {mses} | {r[enc]['effective_rank']:.1f} | "
                         f"{r[enc]['effective_rank_mean_pool']:.2f} |")
    lines += ["", f"Over {len(seeds)} seeds (mean +- sample std):", "",
              "| | Act. | Dyn. | Prop. | eff. rank, mean pool |", "|---|---|---|---|---|"]
    for name, enc in (("Base JEPA", "base"), ("+ Stage I LoRA", "adapted")):
        e = summ[enc]
        lines.append(f"| {name} | " + " | ".join(f"{e[k]['mean']:.4f} +- {e[k]['std']:.4f}"
                                                  for k in TARGETS)
                     + f" | {e['effective_rank_mean_pool']['mean']:.2f} +- "
                       f"{e['effective_rank_mean_pool']['std']:.2f} |")
    imp, better = summ["improvement"], summ["adapted_better"]
    lines.append("| Relative improvement (ours) | " + " | ".join(
        f"{100 * imp[k]['mean']:.1f}% +- {100 * imp[k]['std']:.1f} ({better[k]}/{len(seeds)} "
        "seeds better)" for k in TARGETS) + " | |")
    pimp = res["paper"]["improvement"]
    lines.append("| Relative improvement (paper) | " + " | ".join(f"{100 * pimp[k]:.1f}%"
                                                               for k in TARGETS) + " | |")
    return "\n".join(lines)


def lora_with_demos(scale: str, base_dir: Path, demos_dir: Path, show: bool) -> Path:
    """Stage ``jepa-lora`` on an explicit demos directory (cached by config + inputs)."""
    from leapbot_lite.config import artifacts_root, config_hash, config_to_dict
    from leapbot_lite.engine.pipeline import is_done, run_stage, stage_config

    check((demos_dir / "done.json").exists(), "--demos", "a complete demos artifact (done.json)",
          str(demos_dir))
    key = config_hash({"config": config_to_dict(stage_config("jepa-lora", scale)),
                       "deps": {"jepa": base_dir.name, "demos": demos_dir.resolve().name}})
    out = artifacts_root() / scale / f"jepa-lora-{key}"
    if not is_done(out):
        run_stage("jepa-lora", scale, out, {"jepa": base_dir, "demos": demos_dir}, progress=show)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.probe_table",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("--scale", default=None)
    ap.add_argument("--out", default=None, help="write <out>.md and <out>.json")
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument("--demos", default=None,
                    help="use this complete demos directory instead of ensure('demos', scale)")
    ap.add_argument("--pool", type=int, default=None,
                    help="override ProbeConfig.pool (tokens pooled to pool x pool per view)")
    ap.add_argument("--lora", default=None,
                    help="use this complete jepa-lora artifact (built from the same jepa and "
                         "demos)")
    ap.add_argument("--seeds", default=None,
                    help="comma list: train jepa and jepa-lora with each train.seed and report "
                         "every probe's mean and spread over them (not with --demos / --lora)")
    ap.add_argument("--variant", default=None,
                    help="build jepa and jepa-lora with this leapbot reproduce variant's "
                         "overrides (e.g. sigreg_anchor; not with --demos)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, stream=sys.stderr)
    from leapbot_lite.config import get_scale
    from leapbot_lite.engine.pipeline import ensure

    scale = get_scale(args.scale)
    show = not args.no_progress
    anchor = anchor_overrides(args.variant)
    check(not (anchor and args.demos), "--variant", "no --demos (the variant builds its own)",
          args.demos)
    if args.seeds is not None:
        return _main_seeds(args, scale, show, argv, anchor)
    base_dir = ensure("jepa", scale, overrides=anchor, progress=show)
    if args.demos is None:
        lora_dir = ensure("jepa-lora", scale, overrides=anchor, progress=show)
        demos_dir = ensure("demos", scale)
    elif args.lora is not None:
        demos_dir, lora_dir = Path(args.demos).resolve(), Path(args.lora).resolve()
        rec = json.loads((lora_dir / "done.json").read_text())
        check(Path(rec["deps"]["jepa"]).name == base_dir.name
              and Path(rec["deps"]["demos"]).name == demos_dir.name, "--lora",
              f"an artifact built from {base_dir.name} and {demos_dir.name}", rec["deps"])
    else:
        demos_dir, lora_dir = Path(args.demos).resolve(), lora_with_demos(scale, base_dir,
                                                                             Path(args.demos), show)
    pcfg = ProbeConfig.preset(scale)
    if args.pool is not None:
        pcfg = ProbeConfig(**{**asdict(pcfg), "pool": args.pool})
    res = run_probes(base_dir, lora_dir, demos_dir, pcfg)
    res.update({"scale": scale, "command": _command(argv),
                "artifacts": {"jepa": base_dir.name, "jepa-lora": lora_dir.name,
                              "demos": demos_dir.name}})
    table = format_table(res)
    print(table, file=sys.stderr)
    if args.out:
        from leapbot_lite.io import atomic_write_bytes, atomic_write_json

        out = Path(args.out)
        atomic_write_json(out.with_suffix(".json"), res)
        md = (f"# Linear probes at scale {scale} (pool {pcfg.pool}x{pcfg.pool} per view)\n\n"
              f"Command: `{res['command']}`\n\n{table}\n\n"
              "Targets are standardised per dimension with the training episodes' statistics "
              "(MSE 1.0 = predicting the mean), so the three MSEs are comparable; only the "
              "relative improvement is comparable with the paper's absolute MSEs.\n")
        atomic_write_bytes(out.with_suffix(".md"), md.encode())
    print(json.dumps({k: res[k] for k in ("improvement", "adapted_better", "scale")}))
    return 0


def _command(argv) -> str:
    args = argv if argv is not None else sys.argv[1:]
    return ("python -m experiments.probe_table " + " ".join(args)).strip()


def _main_seeds(args, scale: str, show: bool, argv, anchor: dict) -> int:
    from leapbot_lite.engine.pipeline import ensure
    from leapbot_lite.io import atomic_write_bytes, atomic_write_json

    check(args.demos is None and args.lora is None, "--seeds",
          "no --demos / --lora (each seed trains its own stages on the pipeline's demos)",
          {"demos": args.demos, "lora": args.lora})
    try:
        seeds = [int(x) for x in args.seeds.split(",") if x.strip()]
    except ValueError:
        seeds = []
    check(len(seeds) >= 1 and all(x >= 0 for x in seeds) and len(set(seeds)) == len(seeds),
          "--seeds", "distinct non-negative ints, e.g. 0,1,2", args.seeds)
    pcfg = ProbeConfig.preset(scale)
    if args.pool is not None:
        pcfg = ProbeConfig(**{**asdict(pcfg), "pool": args.pool})
    demos_dir = ensure("demos", scale, progress=show)
    res = {"scale": scale, "command": _command(argv), "config": asdict(pcfg), "seeds": {},
           "artifacts": {"demos": demos_dir.name}}
    for seed in seeds:
        base_dir, lora_dir = seed_stages(scale, seed, show, anchor)
        r = run_probes(base_dir, lora_dir, demos_dir, pcfg, with_pixels=False)
        r["artifacts"] = {"jepa": base_dir.name, "jepa-lora": lora_dir.name}
        res["seeds"][str(seed)] = r
        res["episodes"] = r["episodes"]
    res["paper"] = res["seeds"][str(seeds[0])]["paper"]
    res["summary"] = summarise_seeds(res["seeds"])
    table = format_seed_table(res)
    print(table, file=sys.stderr)
    if args.out:
        out = Path(args.out)
        atomic_write_json(out.with_suffix(".json"), res)
        n = res["episodes"]
        md = (f"# Linear probes at scale {scale}, {len(seeds)} training seeds (pool "
              f"{pcfg.pool}x{pcfg.pool} per view)\n\nCommand: `{res['command']}`\n\n"
              f"Each seed trains the base JEPA and Stage I LoRA (`train.seed`); the probes fit on "
              f"{n['train']} training episodes and are scored on {n['test']} held-out episodes "
              "(never seen by Stage I). Standardised MSE: 1.0 = predicting the training mean; "
              "only the relative improvement is comparable with the paper's absolute MSEs.\n\n"
              f"{table}\n")
        atomic_write_bytes(out.with_suffix(".md"), md.encode())
    print(json.dumps({"improvement": res["summary"]["improvement"], "scale": scale}))
    return 0


if __name__ == "__main__":  # pragma: no cover
    from leapbot_lite.config import ConfigError

    try:
        sys.exit(main())
    except ConfigError as e:  # a user error: one line, exit 2
        print(f"python -m experiments.probe_table: error: {e}", file=sys.stderr)
        sys.exit(2)
