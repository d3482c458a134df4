"""Held-out action MSE of the full model against the no-semantic ablation, as a table.

    python -m experiments.policy_compare --scale small [--out runs/policy_heldout_small]

Both policies train through the pipeline on the same cached latents (same demos, same
held-out episodes, same budget: only ``use_semantic`` differs), equivalent to
``leapbot train policy --scale S`` and ``leapbot train policy --scale S --set use_semantic=false``. The
metric is the MSE between chunks sampled with cached inference (10 Euler steps) and the
expert's chunks on evenly spaced windows of the held-out episodes, in real units (rad^2 for
the joints, the gripper command in [0, 1]), valid (un-padded) steps only. It is an open-loop
proxy: closed-loop success is ``leapbot eval``'s. Writes ``OUT.md`` and ``OUT.json``.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

from leapbot_lite.config import get_scale, repo_root
from leapbot_lite.io import atomic_write_bytes, atomic_write_json

VARIANTS = (("full (semantic + future)", {}), ("no semantic", {"use_semantic": False}))


def evaluate_dir(d: Path) -> dict:
    """A policy artifact's summary with the held-out metrics recomputed from its weights."""
    from leapbot_lite.policy.analysis import heldout_dataset
    from leapbot_lite.policy.stages import heldout_action_mse, load_policy

    s = json.loads((Path(d) / "done.json").read_text())["summary"]
    model = load_policy(d)
    cfg = model.cfg
    s.update(heldout_action_mse(model, heldout_dataset(model), cfg.heldout_windows,
                                 cfg.train.seed + 3))
    return s


def run(scale: str, progress: bool = True, dirs: list[Path] | None = None) -> dict:
    """Train (or reuse) both variants through the pipeline; or evaluate given artifact ``dirs``
    (full first, then no-semantic: e.g. runs made with ``run_stage`` outside the cache)."""
    from leapbot_lite.engine.pipeline import ensure

    rows = []
    for i, (name, overrides) in enumerate(VARIANTS):
        t0 = time.perf_counter()
        if dirs:
            d = Path(dirs[i])
        else:
            d = ensure("policy", scale, overrides={"policy": overrides} if overrides else None,
                       progress=progress)
        s = evaluate_dir(d)
        rows.append({"variant": name, "artifact": d.name, "steps": s["steps"],
                     "heldout_action_mse": s["heldout_action_mse"],
                     "heldout_action_mse_normalized": s["heldout_action_mse_normalized"],
                     "heldout_joint_mse": s.get("heldout_joint_mse"),
                     "hold_baseline_joint_mse": s.get("hold_baseline_joint_mse"),
                     "heldout_windows": s["heldout_windows"], "losses": s["losses"],
                     "heldout_losses": s["heldout_losses"], "train_episodes": s["train_episodes"],
                     "heldout_episodes": s["heldout_episodes"],
                     "seconds_this_call": round(time.perf_counter() - t0, 1)})
    full, base = rows[0]["heldout_action_mse"], rows[1]["heldout_action_mse"]
    cmd = f"python -m experiments.policy_compare --scale {scale}"
    if dirs:
        cmd += " --policies " + " ".join(str(d) for d in dirs)
    return {"scale": scale, "rows": rows, "full_lower": full < base,
            "ratio_full_over_no_semantic": round(full / base, 4), "command": cmd,
            "machine": f"{platform.machine()}, python {platform.python_version()}"}


def to_markdown(res: dict) -> str:
    lines = [f"# Held-out action MSE, full model vs no semantic context ({res['scale']} scale)", "",
             f"Command: `{res['command']}`", "",
             "| variant | steps | held-out action MSE (real units) | normalised MSE | "
             "joint MSE (rad^2) | hold-still joint MSE | held-out L_action | windows |",
             "|---|---|---|---|---|---|---|---|"]
    for r in res["rows"]:
        lines.append(f"| {r['variant']} | {r['steps']} | {r['heldout_action_mse']:.5f} | "
                     f"{r['heldout_action_mse_normalized']:.4f} | {r['heldout_joint_mse']:.5f} | "
                     f"{r['hold_baseline_joint_mse']:.5f} | "
                     f"{r['heldout_losses']['action']:.4f} | {r['heldout_windows']} |")
    verdict = "lower" if res["full_lower"] else "NOT lower"
    lines += ["", f"The full model's held-out MSE is {verdict} than the no-semantic baseline's "
              f"(ratio {res['ratio_full_over_no_semantic']}).", "",
              "Open-loop proxy on held-out demo episodes (cached inference, 10 Euler steps, valid "
              "steps only); closed-loop success rates are in the evaluation tables. Same latents, "
              "split and budget for both rows; only `use_semantic` differs. 'Hold-still' is the "
              "reference of commanding the current joint positions for the whole chunk; "
              "normalised MSE 1 is about predicting the per-dimension mean action."]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.policy_compare")
    p.add_argument("--scale", default=None)
    p.add_argument("--out", type=Path, default=None, help="path without suffix")
    p.add_argument("--policies", type=Path, nargs=2, default=None, metavar=("FULL", "NO_SEMANTIC"),
                   help="evaluate these policy artifacts instead of training through the cache")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    scale = get_scale(args.scale)
    out = args.out or repo_root() / "figures" / f"policy_heldout_{scale}"
    res = run(scale, progress=not args.no_progress, dirs=args.policies)
    atomic_write_json(out.with_suffix(".json"), res)
    atomic_write_bytes(out.with_suffix(".md"), to_markdown(res).encode())
    print(json.dumps({k: res[k] for k in ("scale", "full_lower", "ratio_full_over_no_semantic")}
                     | {"mse": {r["variant"]: r["heldout_action_mse"] for r in res["rows"]}}))
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
