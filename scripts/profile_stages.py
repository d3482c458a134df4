"""Where the small stages besides the policy spend their time (``docs/performance.md``).

Each stage runs a slice of its own work under ``cProfile`` (the functions the stage calls, on
the small presets), and the script prints, per stage, the slice's wall time, its cumulative
time in the stage's phases and the functions with the most self time::

    OMP_NUM_THREADS=1 .venv/bin/python scripts/profile_stages.py [--stages demos,suite,jepa,jepa-lora,isae,latents]

Slices: ``demos`` 4 DART episodes in one process; ``suite`` 2 videos of one domain; ``jepa`` /
``jepa-lora`` / ``isae`` their stage with 20 / 20 / 40 training steps (the ISAE's token
extraction runs in full); ``latents`` the encoding of 4 demo episodes (both views) and their
windows. The prerequisites are the small stages of ``$LEAPBOT_ARTIFACTS`` (built if missing).
One thread (``torch.set_num_threads``), so the shares hold for the stages' own processes.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import sys
import tempfile
import time
from pathlib import Path

# the phases reported per stage: (label, the end of the function's file name, its name);
# a phase's time is the cumulative time (callees included) of the outermost such function
TRAINING = (("training steps (Trainer.fit)", "engine/trainer.py", "fit"),
            ("backward", "~", "<method 'run_backward' of 'torch._C._EngineBase' objects>"))
PHASES = {
    "demos": (("environment step", "sim/task.py", "step"),
              ("physics (mj_step)", "~", "<built-in method mujoco._functions.mj_step>"),
              ("rendering both views", "sim/render.py", "render"),
              ("expert (act)", "sim/expert.py", "act"),
              ("episode write (npz)", "data/episodes.py", "write_episode")),
    "suite": (("rendering", "dm_control/mujoco/engine.py", "render"),
              ("physics", "dm_control/rl/control.py", "step")),
    "jepa": (*TRAINING, ("collapse check (pooled_rank)", "jepa/probes.py", "pooled_rank")),
    "jepa-lora": (*TRAINING, ("collapse check (pooled_rank)", "jepa/probes.py", "pooled_rank")),
    "isae": (("JEPA token extraction", "isae/stages.py", "extract_tokens"),
             ("episode decoding (zlib)", "~", "<method 'decompress' of 'zlib.Decompress' objects>"),
             *TRAINING, ("SIGReg (forward)", "isae/sigreg.py", "forward")),
    "latents": (("episode decoding", "data/episodes.py", "episode"),
                ("JEPA + ISAE encoding", "policy/encode.py", "encode_clips"),
                ("windows", "data/windows.py", "__getitem__")),
}


def _demos(tmp: Path) -> None:
    from leapbot_lite.data.demos import generate_demos
    from leapbot_lite.data.stages import DemoConfig

    cfg = DemoConfig.preset("small")
    generate_demos(tmp / "demos", cfg.world_config(), episodes=4, seed=0, progress=False,
                   action_noise=cfg.action_noise)


def _suite(tmp: Path) -> None:
    import dataclasses

    from leapbot_lite.jepa.suite_videos import SuiteConfig, render_domain

    render_domain(dataclasses.replace(SuiteConfig.preset("small"), videos_per_domain=2), "walker",
                  show_progress=False)


def _stage(name: str, steps: int):
    def run(tmp: Path) -> str:
        import json

        from leapbot_lite.engine import pipeline

        deps = {d: pipeline.ensure(d, "small", progress=False) for d in pipeline.STAGES[name].deps}
        pipeline.run_stage(name, "small", tmp / name, deps, steps=steps, progress=False,
                           force=True)
        logged = [json.loads(x) for x in (tmp / name / "metrics.jsonl").read_text().splitlines()]
        logged = [r for r in logged if "wall_s" in r]
        a, b = logged[0], logged[-1]
        per_step = (b["wall_s"] - a["wall_s"]) / (b["step"] - a["step"])
        return f"{1000 * per_step:.0f} ms per training step (steps {a['step']}-{b['step']})"
    return run


def _latents(tmp: Path) -> None:
    from leapbot_lite.data import EpisodeDir, WindowDataset
    from leapbot_lite.engine import pipeline
    from leapbot_lite.isae import load_isae
    from leapbot_lite.jepa import load_feature_extractor
    from leapbot_lite.policy.encode import encode_frames
    from leapbot_lite.policy.latents import LatentsConfig

    cfg = LatentsConfig.preset("small")
    demos = pipeline.ensure("demos", "small", progress=False)
    fx = load_feature_extractor(pipeline.ensure("jepa-lora", "small", progress=False))
    isae = load_isae(pipeline.ensure("isae", "small", progress=False)).eval()
    d = EpisodeDir(demos)
    windows = WindowDataset(demos, horizon=cfg.horizon, future_k=cfg.future_k, views=())
    for e in windows.episodes[:4]:
        ep = d.episode(e, keys=tuple(cfg.views))
        for v in cfg.views:
            encode_frames(fx, isae, ep[v], cfg.encode_batch, cfg.obs_clip)
    for i in range(sum(windows.lengths[:4])):
        windows[i]


SLICES = {"demos": _demos, "suite": _suite, "jepa": _stage("jepa", 20),
          "jepa-lora": _stage("jepa-lora", 20), "isae": _stage("isae", 40), "latents": _latents}
STAGES = tuple(SLICES)


def profile(name: str, top: int = 12) -> str:
    """Run one stage's slice under cProfile; its report as markdown."""
    prof = cProfile.Profile()
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        note = prof.runcall(SLICES[name], Path(tmp))
        wall = time.perf_counter() - t0
    stats = pstats.Stats(prof)
    rows = stats.stats  # (file, line, fn) -> (cc, nc, tottime, cumtime, callers)
    lines = [f"### {name}: {wall:.1f} s" + (f", {note}" if note else ""), "",
             "| phase (cumulative) | s | share |", "|---|---:|---:|"]
    for label, file, fn in PHASES[name]:
        cum = max((v[3] for k, v in rows.items() if k[0].endswith(file) and k[2] == fn),
                  default=0.0)
        lines.append(f"| {label} | {cum:.2f} | {100 * cum / wall:.0f} % |")
    lines += ["", "| function (self time) | calls | s | share |", "|---|---:|---:|---:|"]
    for (file, line, fn), v in sorted(rows.items(), key=lambda kv: -kv[1][2])[:top]:
        where = fn if file == "~" else f"{Path(file).parent.name}/{Path(file).name}:{fn}"
        lines.append(f"| `{where}` | {v[1]} | {v[2]:.2f} | {100 * v[2] / wall:.0f} % |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--stages", default=",".join(STAGES))
    ap.add_argument("--top", type=int, default=12, help="functions listed per stage")
    args = ap.parse_args(argv)
    names = [s for s in args.stages.split(",") if s]
    bad = [s for s in names if s not in STAGES]
    if bad:
        print(f"profile_stages: error: --stages: expected names from {STAGES}, got {bad}",
              file=sys.stderr)
        return 2
    import torch

    torch.set_num_threads(1)
    for name in names:
        print(profile(name, args.top), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
