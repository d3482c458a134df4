"""``leapbot bench render``: our fast renderer against dm_control's plain ``physics.render``.

Both render the same states of the same scene (the frames of one expert episode, replayed from
``qpos``) from both cameras at the preset's image size, in the same process and run:

* ours: :class:`~leapbot_lite.sim.render.MultiViewRenderer` in ``fast`` mode (both views in
  one pass of one reused context, coarse meshes, no shadows/reflections/skybox);
* baseline: ``physics.render(S, S, camera_id=cam)`` with dm_control's defaults, i.e. the
  "pretty" look with shadows and reflections.

Prints ``fps`` (frames/s, both views counted), ``baseline_fps``, ``ratio`` and the facts.
"""

from __future__ import annotations

import logging
import os

import numpy as np

log = logging.getLogger(__name__)


def _states(env, seed: int = 0, n: int = 40) -> np.ndarray:
    from leapbot_lite.sim.expert import Expert, rollout

    ep = rollout(env, Expert(env), seed, max_steps=n, record=False)
    return ep["qpos"].astype(np.float64)


def bench_render(args) -> dict:
    """Measure fast-vs-baseline rendering fps; returns the JSON-able result dict."""
    import mujoco

    from leapbot_lite.bench import timed_loop
    from leapbot_lite.config import get_scale
    from leapbot_lite.sim.render import MultiViewRenderer
    from leapbot_lite.sim.task import WorldConfig, make_env

    scale = get_scale(getattr(args, "scale", None))
    seconds = float(getattr(args, "seconds", None) or 3.0)
    min_frames = int(getattr(args, "min_frames", None) or 20)
    cfg = WorldConfig.preset(scale)
    env = make_env(cfg)
    states = _states(env)
    m, d, S, physics = env.model, env.data, cfg.image_size, env.physics

    fast = MultiViewRenderer(m, S, mode="fast")

    def pose(i):
        d.qpos[:] = states[i % len(states)]
        mujoco.mj_kinematics(m, d)
        mujoco.mj_camlight(m, d)

    def ours(i):
        pose(i)
        fast.render(d, copy=False)

    def baseline(i):
        pose(i)
        physics.render(S, S, camera_id="third")
        physics.render(S, S, camera_id="wrist")

    # Interleave so that load from other processes hits both measurements alike;
    # totals per renderer: [frames, wall s, process CPU s incl. llvmpipe threads]
    totals = {ours: [0, 0.0, 0.0], baseline: [0, 0.0, 0.0]}
    for render_both in (ours, baseline, ours, baseline):   # both cameras: 2 frames a call
        n, wall, cpu_s = timed_loop(render_both, seconds / 2, (min_frames + 1) // 2)
        totals[render_both] = [t + x for t, x in zip(totals[render_both], (2 * n, wall, cpu_s))]
    (frames, wall, cpu_s), (b_frames, b_wall, b_cpu_s) = totals[ours], totals[baseline]
    fps, base = frames / wall, b_frames / b_wall
    img_ours, img_base = fast.render(d)["third"], physics.render(S, S, camera_id="third")
    fast.close()
    return {"fps": round(fps, 1), "baseline_fps": round(base, 1), "ratio": round(fps / base, 2),
            "cpu_ms_per_frame": round(cpu_s / frames * 1e3, 3),
            "baseline_cpu_ms_per_frame": round(b_cpu_s / b_frames * 1e3, 3),
            "load_avg_1min": round(os.getloadavg()[0], 2), "cpu_count": os.cpu_count(),
            "image_size": S, "views": 2, "frames": frames, "baseline_frames": b_frames,
            "seconds_per_measurement": seconds / 2, "scale": scale,
            # fast vs pretty look of the same state (shadows, reflections, MSAA, mesh detail)
            "fast_vs_pretty_mean_abs_diff": round(float(np.abs(img_ours.astype(int) - img_base)
                                                        .mean()), 2),
            "baseline": "dm_control physics.render (default flags: shadows, reflections)",
            "gl": os.environ.get("MUJOCO_GL")}
