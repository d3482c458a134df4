"""The data layer on the real UR5 world (small images, 2 short episodes; a few seconds)."""

import dataclasses
import json

import numpy as np
import pytest

sim = pytest.importorskip("leapbot_lite.sim")

from leapbot_lite.data import EpisodeDir, WindowDataset, generate_demos
from leapbot_lite.data.episodes import episode_filename


@pytest.fixture(scope="module")
def cfg():
    # short episodes (they time out before the place phase): the data path, not the expert
    return dataclasses.replace(sim.WorldConfig.preset("toy"), image_size=32, max_steps=20)


def test_real_episodes_round_trip_and_resume(cfg, tmp_path):
    s = generate_demos(tmp_path, cfg, episodes=1, seed=5, progress=False)
    first = (tmp_path / episode_filename(0)).read_bytes()
    s = generate_demos(tmp_path, cfg, episodes=2, seed=5, progress=False)
    assert (s["episodes"], s["generated"], s["skipped"]) == (2, 1, 1)
    assert (tmp_path / episode_filename(0)).read_bytes() == first
    d = EpisodeDir(tmp_path)
    env = sim.make_env(cfg)
    assert d.manifest["model_signature"] == env.model_signature()
    ref = sim.rollout(env, sim.Expert(env), 6)  # episode 1 = seed 5 + 1, recomputed directly
    ep = d.episode(1)
    for k in ("third", "wrist", "proprio", "actions", "qpos", "tcp"):
        np.testing.assert_array_equal(ep[k], ref[k])
    assert ep["third"].shape[1:] == (32, 32, 3)
    assert ep.get("agent_info", []) == json.loads(json.dumps(ref["agent_info"]))  # expert phases
    for k in ("instruction", "success", "failure_reason", "seed", "model_signature", "control_hz"):
        assert ep["meta"][k] == ref["meta"][k]
    assert s["success_rate"] == np.mean([d.meta(i)["success"] for i in range(2)])
    w = WindowDataset(tmp_path, horizon=4, future_k=2, only_success=False)[0]
    assert w["third"].shape == (32, 32, 3) and w["instruction"] == d.meta(0)["instruction"]


def test_noisy_demos_store_the_settings_and_refuse_other_ones(cfg, tmp_path):
    from leapbot_lite.config import ConfigError
    from leapbot_lite.data.episodes import EpisodeError
    from leapbot_lite.sim.dart import ActionNoise

    noise = {"sigma": 0.08, "p_start": 0.3}
    generate_demos(tmp_path, cfg, episodes=1, seed=5, progress=False, action_noise=noise)
    d = EpisodeDir(tmp_path)
    assert d.manifest["generator"]["action_noise"] == dataclasses.asdict(ActionNoise(**noise))
    env = sim.make_env(cfg)
    ref = sim.rollout(env, sim.Expert(env), 5, noise=ActionNoise(**noise))
    np.testing.assert_array_equal(d.episode(0)["qpos"], ref["qpos"])
    assert d.episode(0)["meta"]["noisy_steps"] == ref["meta"]["noisy_steps"] > 0
    with pytest.raises(EpisodeError, match="action_noise"):   # resuming with other noise
        generate_demos(tmp_path, cfg, episodes=1, seed=5, progress=False,
                       action_noise={"sigma": 0.02})
    with pytest.raises(EpisodeError, match="action_noise"):   # or with none
        generate_demos(tmp_path, cfg, episodes=1, seed=5, progress=False)
    with pytest.raises(ConfigError, match="signa"):
        generate_demos(tmp_path / "x", cfg, episodes=1, progress=False, action_noise={"signa": 1})


def test_cli_json_line(cfg, tmp_path, capsys):
    from leapbot_lite.cli import main

    out = tmp_path / "d"
    rc = main(
        [
            "demos",
            "--episodes",
            "1",
            "--seed",
            "0",
            "--out",
            str(out),
            "--set",
            "image_size=32",
            "--perturb",
            "lighting=0.5",
            "--workers",
            "1",
            "--json",
            "--no-progress",
        ]
    )
    assert rc == 0
    lines = capsys.readouterr().out.strip().splitlines()
    summary = json.loads(lines[-1])
    for key in ("episodes", "success_rate", "frames", "frames_per_s", "out"):
        assert key in summary
    assert summary["episodes"] == 1 and summary["perturbation"] == {"lighting": 0.5}
    assert EpisodeDir(out).episode(0)["meta"]["perturbation"]["lighting"] == 0.5
    assert main(["demos", "--episodes", "1", "--out", str(out), "--perturb", "gravity=1"]) == 2
