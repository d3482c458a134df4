"""The scripted expert, ``rollout`` (the episode contract), ``leapbot expert``, ``bench render``."""

import argparse
import json
import subprocess
import sys

import numpy as np
import pytest

from leapbot_lite.sim import Expert, rollout
from leapbot_lite.sim.expert import tool_down_matrix
from leapbot_lite.sim.task import WorldConfig, make_env


@pytest.fixture(scope="module")
def env():
    return make_env(WorldConfig.preset("toy"))


def test_ik_reaches_tool_down_target(env):
    env.reset(0, images=False)
    ex = Expert(env)
    target = np.array([-0.2, 0.4, 0.1])
    q = ex.ik(env.data.qpos[env.arm_qadr].copy(), target, tool_down_matrix(0.3), iters=50)
    np.testing.assert_allclose(env.fk_tcp(q), target, atol=1e-3)


def test_rollout_contract_and_expert_success(env):
    ep = rollout(env, Expert(env), seed=0, record=True)
    T, S = ep["meta"]["steps"], env.cfg.image_size
    assert ep["third"].shape == (T, S, S, 3) and ep["wrist"].dtype == np.uint8
    assert ep["actions"].shape == (T, 7) and ep["proprio"].shape == (T, 7)
    assert ep["qpos"].shape == (T, env.model.nq) and ep["tcp"].shape == (T, 3)
    assert len(ep["agent_info"]) == T and "phase" in ep["agent_info"][0]
    meta = ep["meta"]
    assert set(meta) >= {"instruction", "success", "failure_reason", "seed", "perturbation",
                         "model_signature", "control_hz", "steps"}
    assert meta["success"] and meta["failure_reason"] is None, meta
    assert 20 <= T <= env.cfg.max_steps
    # row t is the observation before action t: the TCP follows the commanded joints
    np.testing.assert_allclose(ep["tcp"][0], env.fk_tcp(ep["qpos"][0][env.arm_qadr]), atol=1e-5)
    assert np.all(ep["actions"][:, 6] >= 0) and np.all(ep["actions"][:, 6] <= 1)


def test_expert_succeeds_on_several_seeds(env):
    results = [rollout(env, Expert(env), seed=s, record=False)["meta"] for s in range(1, 7)]
    wins = sum(r["success"] for r in results)
    assert wins >= 5, [(r["instruction"], r["failure_reason"]) for r in results]


def test_rollout_is_deterministic(env):
    a = rollout(env, Expert(env), seed=3, max_steps=15, record=True)
    b = rollout(env, Expert(env), seed=3, max_steps=15, record=True)
    for k in ("third", "wrist", "actions", "qpos"):
        np.testing.assert_array_equal(a[k], b[k])


def test_truncated_rollout_reports_timeout(env):
    ep = rollout(env, Expert(env), seed=0, max_steps=5, record=False)
    assert ep["meta"]["steps"] == 5 and ep["meta"]["failure_reason"] == "timeout"
    assert "third" not in ep


def test_expert_under_perturbations():
    env = make_env(WorldConfig.preset("toy"), {"robot": 0.5, "layout": 0.5, "lighting": 1.0})
    metas = [rollout(env, Expert(env), seed=s, record=False)["meta"] for s in (0, 1, 2)]
    assert sum(m["success"] for m in metas) >= 2, metas


def test_cli_expert_json_line():
    out = subprocess.run([sys.executable, "-m", "leapbot_lite.cli", "expert", "--episodes", "2",
                          "--seed", "4", "--json"], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    lines = out.stdout.strip().splitlines()
    assert len(lines) == 1
    res = json.loads(lines[0])
    assert set(res) >= {"success_rate", "episodes", "failure_reasons", "mean_length", "wall_s"}
    assert res["episodes"] == 2 and 0 <= res["success_rate"] <= 1


def test_cli_expert_rejects_bad_perturbation():
    out = subprocess.run([sys.executable, "-m", "leapbot_lite.cli", "expert", "--episodes", "1",
                          "--perturb", "fog=0.5"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and "perturb" in out.stderr


def test_bench_render_reports_both_measurements():
    from leapbot_lite.sim.bench_render import bench_render

    res = bench_render(argparse.Namespace(scale="toy", seconds=0.2, min_frames=2, json=True))
    assert res["fps"] > 0 and res["baseline_fps"] > 0
    assert res["ratio"] == pytest.approx(res["fps"] / res["baseline_fps"], rel=0.02)
    assert res["image_size"] == 64 and res["views"] == 2


def test_expert_act_without_explicit_reset(env):
    ex = Expert(env)
    obs = env.reset(2, images=False)
    fruit = env.object_pose(env.fruit)[0][:2]
    d0 = np.linalg.norm(env.tcp_position()[:2] - fruit)
    for _ in range(12):
        obs, *_ = env.step(ex.act(obs), images=False)
    assert np.linalg.norm(env.tcp_position()[:2] - fruit) < 0.3 * d0   # it went to the fruit
    obs = env.reset(3, images=False)      # new episode: the expert restarts by itself
    a = ex.act(obs)
    assert a.shape == (7,) and a.dtype == np.float32 and ex.phase == "approach"
