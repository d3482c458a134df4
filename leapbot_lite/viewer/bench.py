"""``leapbot bench viewer``: recording size and server-side time per frame, 200-step episode
of scripted-expert rollouts with a predicted tool path every 4 steps (``synthetic_plan``).

``recording_bytes`` (the ``.viser`` file) is held against ``SIZE_LIMIT_MB`` and the episode's
``.npz``; ``frame_ms`` (``EpisodePlayer.apply_frame``: wall median / p95, and the calling
thread's CPU time ``frame_cpu_ms``) against ``FRAME_LIMIT_MS``; ``gui_frame_ms`` adds the GUI of
``EpisodeViewer``. Baselines: one node per geom at its world pose, every frame
(``per_geom_frame_ms``), and ``mj_kinematics`` alone (``kinematics_ms``).
"""

from __future__ import annotations

import time

import numpy as np

STEPS = 200
SIZE_LIMIT_MB = 2.0
FRAME_LIMIT_MS = 5.0


def bench_episode(steps: int = STEPS):
    """``(episode dict, model, signature, source)``: ``steps`` expert steps in the real world."""
    from leapbot_lite.sim import Expert, WorldConfig, make_env, rollout

    env = make_env(WorldConfig.preset("toy"))
    parts = []   # the rollouts of seeds 0, 1, ...
    while sum(len(p["qpos"]) for p in parts) < steps:
        parts.append(rollout(env, Expert(env), len(parts)))
    keys = ("third", "wrist", "proprio", "actions", "qpos", "tcp")
    out = {k: np.concatenate([p[k] for p in parts])[:steps] for k in keys}
    out["meta"] = dict(parts[0]["meta"], steps=steps, seeds=list(range(len(parts))))
    return out, env.model, env.model_signature(), f"sim expert seeds 0..{len(parts) - 1}"


def _timed(fn, n: int) -> dict:
    wall, cpu = [], []
    for i in range(n):
        w0, c0 = time.perf_counter(), time.thread_time()
        fn(i)
        cpu.append(time.thread_time() - c0)
        wall.append(time.perf_counter() - w0)
    wall_ms, cpu_ms = 1e3 * np.asarray(wall), 1e3 * np.asarray(cpu)
    return {"median": float(np.median(wall_ms)), "p95": float(np.percentile(wall_ms, 95)),
            "cpu_median": float(np.median(cpu_ms))}


def synthetic_plan(episode: dict, every: int = 4, horizon: int = 8, seed: int = 0) -> list:
    """``predicted_tcp`` for ``episode``: every ``every`` steps, the logged TCP ``horizon``
    steps ahead plus a small drift, of which the first ``every`` were executed."""
    rng = np.random.default_rng(seed)
    tcp = np.asarray(episode["tcp"], dtype=np.float64)
    T = len(tcp)
    out = []
    for step in range(0, T, every):
        idx = np.clip(np.arange(step, step + horizon), 0, T - 1)
        drift = np.cumsum(rng.normal(scale=0.004, size=(horizon, 3)), axis=0)
        out.append((step, tcp[idx] + drift, min(every, horizon)))
    return out


def bench_viewer(args) -> dict:
    import mujoco

    from leapbot_lite.data.episodes import encode_episode
    from leapbot_lite.viewer.player import EpisodePlayer, EpisodeViewer, start_server, stop_server
    from leapbot_lite.viewer.record import client_html_bytes, record_bytes
    from leapbot_lite.viewer.scene import DEFAULT_GROUPS, geom_rgba

    ep, model, signature, source = bench_episode(STEPS)
    plan = synthetic_plan(ep, every=4, horizon=8)
    T = len(ep["qpos"])

    t0 = time.perf_counter()
    rec = record_bytes(ep, plan, model=model, signature=signature)
    record_s = time.perf_counter() - t0
    rec_noimg = record_bytes(ep, plan, model=model, signature=signature, images=False)
    npz_bytes = len(encode_episode(ep))
    client = client_html_bytes()

    server = start_server("127.0.0.1", 0)
    try:
        player = EpisodePlayer(server, model)
        player.load(ep, plan, signature)
        for t in range(T):  # warm-up pass (first-time encoders, caches)
            player.apply_frame(t)
        frame = _timed(lambda i: player.apply_frame(i % T), T)
        # naive scene: one top-level node per visible geom, world pose sent every frame
        naive = {g: server.scene.add_frame(f"/naive/g{g}", show_axes=False)
                 for g in range(model.ngeom)
                 if int(model.geom_group[g]) in DEFAULT_GROUPS and geom_rgba(model, g)[3] > 0}
        data = mujoco.MjData(model)

        def kin(i):
            data.qpos[:] = ep["qpos"][i % T]
            mujoco.mj_kinematics(model, data)

        def per_geom_frame(i):
            kin(i)
            quat = np.zeros(4)
            with server.atomic():
                for g, h in naive.items():
                    mujoco.mju_mat2Quat(quat, data.geom_xmat[g])
                    h.position = data.geom_xpos[g]
                    h.wxyz = quat

        per_geom = _timed(per_geom_frame, T)
        kinematics = _timed(kin, T)
    finally:
        stop_server(server)
    viewer = EpisodeViewer(ep, model=model, signature=signature, predicted_tcp=plan)
    try:
        gui = _timed(lambda i: viewer.set_step(i % T), T)
    finally:
        viewer.stop()

    rec_mb = len(rec["viser"]) / 2**20
    return {
        "episode_steps": T,
        "episode_source": source,
        "image_size": int(ep["third"].shape[1]),
        "moving_bodies": int(len(player.scene.moving)),
        "recording_bytes": len(rec["viser"]),
        "recording_mb": round(rec_mb, 3),
        "recording_no_images_bytes": len(rec_noimg["viser"]),
        "html_bytes": len(rec["html"]),
        "client_bytes": client,
        "html_minus_client_bytes": len(rec["html"]) - client,
        "record_seconds": round(record_s, 2),
        "frame_ms": round(frame["median"], 3),
        "frame_ms_p95": round(frame["p95"], 3),
        "frame_cpu_ms": round(frame["cpu_median"], 3),
        "gui_frame_ms": round(gui["median"], 3),
        "baseline_episode_npz_bytes": npz_bytes,
        "recording_over_npz": round(len(rec["viser"]) / npz_bytes, 3),
        "baseline_per_geom_frame_ms": round(per_geom["median"], 3),
        "baseline_per_geom_nodes": len(naive),
        "frame_over_per_geom": round(frame["median"] / max(per_geom["median"], 1e-9), 3),
        "kinematics_ms": round(kinematics["median"], 4),
        "limit_recording_mb": SIZE_LIMIT_MB,
        "limit_frame_ms": FRAME_LIMIT_MS,
        "recording_ok": bool(rec_mb < SIZE_LIMIT_MB),
        "frame_ok": bool(frame["median"] < FRAME_LIMIT_MS),
    }
