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
import time

import numpy as np

log = logging.getLogger(__name__)


def _states(env, seed: int = 0, n: int = 40) -> np.ndarray:
    from leapbot_lite.sim.expert import Expert, rollout

    ep = rollout(env, Expert(env), seed, max_steps=n, record=False)
    return ep["qpos"].astype(np.float64)


def _timed(render_both, states, seconds: float, min_frames: int = 20) -> tuple[float, int, float]:
    """(frames/s, frames, CPU ms/frame of this process incl. llvmpipe threads) of
    ``render_both(qpos)`` (both cameras: 2 frames) for about ``seconds``."""
    render_both(states[0])   # warm-up (context, textures, shaders)
    frames, t0, c0 = 0, time.perf_counter(), time.process_time()
    i = 0
    while True:
        render_both(states[i % len(states)])
        frames += 2
        i += 1
        dt = time.perf_counter() - t0
        if dt >= seconds and frames >= min_frames:
            return frames / dt, frames, (time.process_time() - c0) / frames * 1e3


def bench_render(args) -> dict:
    """Measure fast-vs-baseline rendering fps; returns the JSON-able result dict."""
    import mujoco

    from leapbot_lite.config import get_scale
    from leapbot_lite.sim.render import MultiViewRenderer
    from leapbot_lite.sim.task import WorldConfig, make_env

    scale = get_scale(getattr(args, "scale", None))
    seconds = float(getattr(args, "seconds", None) or 3.0)
    min_frames = int(getattr(args, "min_frames", None) or 20)
    cfg = WorldConfig.preset(scale)
    env = make_env(cfg)
    states = _states(env)
    m, d, S = env.model, env.data, cfg.image_size

    fast = MultiViewRenderer(m, S, mode="fast")

    def ours(q):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_camlight(m, d)
        fast.render(d, copy=False)

    physics = env.physics

    def baseline(q):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_camlight(m, d)
        physics.render(S, S, camera_id="third")
        physics.render(S, S, camera_id="wrist")

    # Interleave so that load from other processes hits both measurements alike.
    fps_a, n_a, cpu_a = _timed(ours, states, seconds / 2, min_frames)
    base_a, nb_a, bcpu_a = _timed(baseline, states, seconds / 2, min_frames)
    fps_b, n_b, cpu_b = _timed(ours, states, seconds / 2, min_frames)
    base_b, nb_b, bcpu_b = _timed(baseline, states, seconds / 2, min_frames)
    fps = (n_a + n_b) / (n_a / fps_a + n_b / fps_b)    # frames over total time
    base = (nb_a + nb_b) / (nb_a / base_a + nb_b / base_b)
    img_ours, img_base = fast.render(d)["third"], physics.render(S, S, camera_id="third")
    fast.close()
    cpu = (cpu_a * n_a + cpu_b * n_b) / (n_a + n_b)
    bcpu = (bcpu_a * nb_a + bcpu_b * nb_b) / (nb_a + nb_b)
    return {"fps": round(fps, 1), "baseline_fps": round(base, 1), "ratio": round(fps / base, 2),
            "cpu_ms_per_frame": round(cpu, 3), "baseline_cpu_ms_per_frame": round(bcpu, 3),
            "load_avg_1min": round(os.getloadavg()[0], 2), "cpu_count": os.cpu_count(),
            "image_size": S, "views": 2, "frames": n_a + n_b, "baseline_frames": nb_a + nb_b,
            "seconds_per_measurement": seconds / 2, "scale": scale,
            # fast vs pretty look of the same state (shadows, reflections, MSAA, mesh detail)
            "fast_vs_pretty_mean_abs_diff": round(float(np.abs(img_ours.astype(int) - img_base)
                                                        .mean()), 2),
            "baseline": "dm_control physics.render (default flags: shadows, reflections)",
            "gl": os.environ.get("MUJOCO_GL")}
