"""Tables and figures of a reproduction, each beside the paper's matching numbers."""

from __future__ import annotations

from pathlib import Path

from leapbot_lite.evaluation import paper_numbers as paper
from leapbot_lite.evaluation.reproduce import FULL_BUDGET, VARIANT_LABELS
from leapbot_lite.evaluation.stats import wilson_interval
from leapbot_lite.io import atomic_write_bytes
from leapbot_lite.sim.perturbations import PERTURBATION_AXES as AXES

_SWAP = "step-0 object loss at t = 1 for other instructions"
_NO_LAYOUT = "ours: no proprio dropout, demos varied along all but layout"
_ALL_NODROP = "ours: no proprio dropout, demos varied along all seven axes"
# the rows of the perturbation table, in order: (variant, label); the "_tool" ones come from
# records merged from commit fdb038f
PERTURBATION_ROWS = (
    ("full", "ours: full model"),
    ("varied_demos", "ours: full model, demos varied along all seven axes"),
    ("varied_no_robot", "ours: full model, demos varied along all but robot"),
    ("varied_appearance", "ours: full model, demos varied along all but robot and layout"),
    ("varied_camera", "ours: full model, demos with varied camera pose"),
    ("varied_layout", "ours: full model, demos with varied layout"),
    ("varied_layout_swap", f"ours: the same, {_SWAP}"),
    ("varied_layout_swap16", "ours: the same, 16 step-0 windows per batch"),
    ("varied_layout_swap_nodrop", f"ours: demos with varied layout, {_SWAP}, no proprio dropout"),
    ("varied_camera_robot", "ours: full model, demos with varied camera pose and robot start pose"),
    ("varied_camera_robot_nodrop", "ours: the same, no proprio dropout"),
    ("varied_appearance_robot_nodrop", _NO_LAYOUT),
    ("varied_appearance_robot_r16", "ours: the same, step-0 windows 16x (not 80x)"),
    ("varied_appearance_robot_12k", f"{_NO_LAYOUT}, 12000 steps"),
    ("varied_appearance_robot_18k", "ours: the same, 18000 steps"),
    ("varied_appearance_robot_3000", f"{_NO_LAYOUT}, 3000 demos"),
    ("varied_appearance_robot_t1", f"{_NO_LAYOUT}, step-0 object loss also at t = 1"),
    ("varied_appearance_robot_swap", f"{_NO_LAYOUT}, {_SWAP}"),
    ("varied_appearance_robot_swap_18k", "ours: the same, 18000 steps"),
    ("varied_demos_nodrop_18k", f"{_ALL_NODROP}, 18000 steps"),
    ("varied_demos_swap_18k", f"ours: the same, {_SWAP}"),
    ("varied_demos_swap", f"{_ALL_NODROP}, {_SWAP}"),
    ("varied_camera_robot_tool", "ours: demos with varied camera pose and robot start pose, "
                                 "tool-target actions (commit fdb038f)"),
    ("varied_no_layout_tool", "ours: tool-target actions, demos varied along all but layout "
                              "(commit fdb038f)"),
    ("raw_visual", "ours: (a) raw frames, no semantic"),
    ("no_semantic", "ours: no semantic, no vision"),
)


def _row(*cells) -> str:
    """One markdown table row of ``cells``."""
    return "| " + " | ".join(map(str, cells)) + " |"


def _head(*names) -> list[str]:
    """A markdown table's header row and its separator."""
    return [_row(*names), "|" + "---|" * len(names)]


def _pct(res: dict | None) -> str:
    if not res:
        return "not run"
    lo, hi = res["ci95"]
    return f"{100 * res['success_rate']:.1f} [{100 * lo:.0f}, {100 * hi:.0f}] (n={res['episodes']})"


def _label(name: str, res: dict | None, ev: dict, budget: str = "clean") -> str:
    """``name``, and for an evaluation merged from another record (``res["baseline"]``: the
    variant trained beside it on the same stages, kept as ``BASELINE/clean``), the row it
    compares with."""
    base = (res or {}).get("baseline")
    if not base:
        return name
    ref = ev.get(f"{base}/{budget}") or ev.get(f"{base}/clean")
    return f"{name}; measured against `{base}`, which gives {_pct(ref)}"


def main_table(r: dict) -> str:
    """The full model, the variants evaluated on the full model's budget (``FULL_BUDGET``)
    and the expert, on the same held-out seeds."""
    ev = r["evaluations"]
    lines = [f"# Closed-loop success ({r['scale']} scale)", "",
             "Success rate in % with the 95% Wilson interval, held-out scene seeds (>= 1e6).", "",
             *_head("agent", "success", "mean length", "failures")]
    rows = [("LeapBot-lite full model", ev.get("full/clean"))]
    rows += [(_label(VARIANT_LABELS[v], ev.get(f"{v}/clean"), ev), ev.get(f"{v}/clean"))
             for v in FULL_BUDGET]
    rows.append(("scripted expert (reference)", ev.get("expert/clean")))
    for name, res in rows:
        if res:
            lines.append(_row(name, _pct(res), f"{res['mean_length']:.1f}",
                              res["failure_reasons"] or "-"))
    spreads = [(label, s) for label, s in (("the full model", seed_spread(ev, "full")),
                                           ("paper_faithful", seed_spread(ev, "paper_faithful")))
               if s["seeds"] > 1]
    if spreads:
        lines += ["", "Training seeds (each a whole policy training on the same latents):", ""]
        lines += [f"- {label}: {s['seeds']} seeds, mean {s['mean']:.1f}%, min {s['min']:.0f}%, "
                  f"max {s['max']:.0f}% ({', '.join(f'{x:.0f}' for x in s['rates'])})"
                  for label, s in spreads]
    return "\n".join(lines) + "\n"


def seed_spread(ev: dict, variant: str) -> dict:
    """Success (%) of ``variant`` and of its other training seeds (``VARIANT_seed1``, ...) on
    the same clean episodes: ``seeds``, ``rates`` (seed 0 first), ``mean``, ``min``, ``max``."""
    base = ev.get(f"{variant}/clean")
    rates = [] if base is None else [100 * base["success_rate"]]
    k = 1
    while base is not None and f"{variant}_seed{k}/clean" in ev:
        other = ev[f"{variant}_seed{k}/clean"]
        if other["episodes"] == base["episodes"] and other.get("seeds") == base.get("seeds"):
            rates.append(100 * other["success_rate"])
        k += 1
    nan = float("nan")
    return {"seeds": len(rates), "rates": rates, "mean": sum(rates) / len(rates) if rates else nan,
            "min": min(rates, default=nan), "max": max(rates, default=nan)}


def _half_width_at_half(n: int) -> float:
    """Half-width, in points, of the 95% Wilson interval of a rate near 50 % over ``n``."""
    lo, hi = wilson_interval(n // 2, n)
    return 50 * (hi - lo)


def perturbation_table(r: dict) -> str:
    ev = r["evaluations"]
    level = r["config"]["perturb_level"]
    body, counts = [], set()
    for variant, label in PERTURBATION_ROWS:
        rows = [ev.get(f"{variant}/perturb/{a}") for a in AXES]
        if not any(rows):
            continue
        done = [100 * x["success_rate"] for x in rows if x]
        cells = [f"{100 * x['success_rate']:.0f}" if x else "-" for x in rows]
        n = sorted({x["episodes"] for x in rows if x})
        counts.update(n)
        body.append(_row(label, "/".join(map(str, n)), *cells, f"{sum(done) / len(done):.1f}"))
    spread = "; ".join(f"{n} episodes: about +-{_half_width_at_half(n):.0f} points"
                       for n in sorted(counts))
    lines = [f"# Seven-axis perturbations at severity {level} ({r['scale']} scale)", "",
             "Analog of the paper's Table 3 (LIBERO-Plus). Ours: success % over the episodes "
             f"per axis of each row (95% interval of a rate near 50 %: {spread}).", "",
             *_head("model", "episodes per axis", *(a.capitalize() for a in AXES), "Avg."), *body]
    for label, row in (("paper: LeapBot-WA", paper.LIBERO_PLUS),
                       ("paper: Fast-WAM", paper.LIBERO_PLUS_FASTWAM)):
        lines.append(_row(label, "-", *(f"{row[a]:.1f}" for a in AXES), f"{row['avg']:.1f}"))
    return "\n".join(lines) + "\n"


def ablation_table(r: dict) -> str:
    ev = r["evaluations"]
    paper_row = {"full": f"{paper.MAIN_ABLATION['full']}",
                 "raw_visual": f"{paper.CONTEXT_ABLATION['no_semantic']} (`tab:ablation_1`)",
                 "no_future": f"{paper.CONTEXT_ABLATION['no_future']} (`tab:ablation_1`)",
                 "no_sigreg": f"{paper.MAIN_ABLATION['isae_no_sigreg']}",
                 "base_jepa": f"{paper.MAIN_ABLATION['base_jepa_no_isae']} (no ISAE either)"}
    lines = [f"# Ablations ({r['scale']} scale, same data and budget)", "",
             "Ours: closed-loop success % [95% Wilson]. Paper: LIBERO average success of the "
             "matching row of `tab:main_ablation` (SIGReg, JEPA rows) or `tab:ablation_1` "
             "(semantic context, future prediction); '-' where the paper has no such row.",
             "", *_head("variant", "ours", "paper")]
    full = ev.get("full/clean-ablation-budget")
    for v, label in VARIANT_LABELS.items():
        if v in FULL_BUDGET:  # on the full model's budget: the closed-loop table
            continue
        res = full if v == "full" else ev.get(f"{v}/clean")
        lines.append(_row(_label(label, res, ev, "clean-ablation-budget"), _pct(res),
                          paper_row.get(v, "-")))
    return "\n".join(lines) + "\n"


def efficiency_measurements(seconds: float) -> dict:
    """Parameters and per-chunk latency (joint vs cached) at toy and small size + paper params."""
    import torch

    from leapbot_lite.mot import MoTConfig, WorldActionMoT
    from leapbot_lite.mot.bench import measure
    from leapbot_lite.mot.model import count_parameters

    out = {}
    for scale in ("toy", "small"):
        m = measure(MoTConfig.preset(scale), seconds)
        out[scale] = {"params_total": m["params"]["total"],
                      "params_inference": m["params"]["inference_path"],
                      "joint_ms": m["joint_ms"], "cached_ms": m["cached_ms"], "ratio": m["ratio"],
                      "ideal_ratio": m["ideal_ratio"], "threads": m["threads"]}
    with torch.device("meta"):
        p = count_parameters(WorldActionMoT(MoTConfig.preset("paper")))
    out["paper"] = {"params_total": p["total"], "params_inference": p["inference_path"],
                    "paper_reported_params": paper.EFFICIENCY["params"],
                    "paper_reported_latency_ms": paper.EFFICIENCY["latency_ms"]}
    return out


def efficiency_table(r: dict) -> str:
    e = r["efficiency"]
    lines = ["# Efficiency: parameters vs per-chunk latency (10 Euler steps, batch 1, CPU)", "",
             *_head("size", "params (total)", "params (inference path)", "joint ms", "cached ms",
                    "cached/joint", "ideal")]
    for s in ("toy", "small"):
        x = e[s]
        lines.append(f"| {s} | {x['params_total']:,} | {x['params_inference']:,} | "
                     f"{x['joint_ms']:.1f} | {x['cached_ms']:.1f} | {x['ratio']:.3f} | "
                     f"{x['ideal_ratio']:.3f} |")
    p = e["paper"]
    lines.append(f"| paper preset (meta device) | {p['params_total']:,} | "
                 f"{p['params_inference']:,} | - | - | - | - |")
    lines += ["", f"The paper reports {p['paper_reported_params'] / 1e9:.1f}B parameters and "
              f"{p['paper_reported_latency_ms']:.0f} ms per inference on its hardware."]
    return "\n".join(lines) + "\n"


def efficiency_figure(r: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    e = r["efficiency"]
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    for s, marker in (("toy", "o"), ("small", "s")):
        x = e[s]
        ax.scatter(x["params_total"], x["joint_ms"], marker=marker, c="tab:red",
                   label=f"{s}: joint denoising")
        ax.scatter(x["params_inference"], x["cached_ms"], marker=marker, c="tab:blue",
                   label=f"{s}: cached (anchor pruned)")
    ax.set(xscale="log", yscale="log", xlabel="parameters used",
           ylabel="per-chunk latency (ms, CPU)",
           title="Static semantic cache: cost per action chunk")
    ax.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_all(r: dict, out: Path) -> list[Path]:
    """Write every table (markdown) and figure (png) of ``results.json`` into ``out``."""
    out = Path(out)
    written = []
    tables = {"main": main_table, "perturbation": perturbation_table}
    if any(k.endswith("/clean") and k.split("/")[0] not in ("full", "expert", *FULL_BUDGET)
           for k in r["evaluations"]):
        tables["ablations"] = ablation_table
    if "efficiency" in r:
        tables["efficiency"] = efficiency_table
    for name, fn in tables.items():
        atomic_write_bytes(out / f"{name}.md", fn(r).encode())
        written.append(out / f"{name}.md")
    if "efficiency" in r:
        efficiency_figure(r, out / "efficiency.png")
        written.append(out / "efficiency.png")
    return written
