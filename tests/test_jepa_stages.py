"""Stages suite -> jepa -> jepa-lora end to end at a tiny size (synthetic demos), overrides."""

import json

import numpy as np
import pytest
import torch

from leapbot_lite.config import ConfigError
from leapbot_lite.engine.pipeline import stage_config
from leapbot_lite.jepa.stages import jepa_config


def test_overrides_reach_nested_fields_and_are_validated():
    c = stage_config("jepa", "toy", **{"model.dim": 32, "model.heads": 2, "model.depth": 1,
                                       "train.steps": "7"})
    assert (c.model.dim, c.model.depth, c.train.steps) == (32, 1, 7)
    assert stage_config("jepa-lora", "toy", **{"lora.rank": 2}).lora.rank == 2
    with pytest.raises(ConfigError, match="jepa.nope"):
        stage_config("jepa", "toy", nope=1)
    with pytest.raises(ConfigError, match=r"jepa\.dim: expected a field of JEPAStageConfig"):
        stage_config("jepa", "toy", dim=32)  # a bare nested name is not searched for
    with pytest.raises(ConfigError, match="dim"):
        stage_config("jepa", "toy", **{"model.dim": 30})  # not divisible by heads: re-validated
    with pytest.raises(ConfigError, match="domains"):
        stage_config("suite", "toy", domains=["mars"])
    assert stage_config("jepa", "toy", sigreg_weight="0.5").sigreg_weight == 0.5
    with pytest.raises(ConfigError, match="sigreg_weight"):
        stage_config("jepa", "toy", sigreg_weight=-1)
    p = jepa_config("paper").model
    assert (p.image_size, p.dim, p.grid) == (384, 1664, (1, 24, 24))


def test_suite_jepa_lora_end_to_end(tmp_path):
    from leapbot_lite.data.demos import generate_demos
    from tests.data_synthetic import SyntheticConfig, synthetic_backend
    from leapbot_lite.engine.pipeline import run_stage
    from leapbot_lite.jepa import load_feature_extractor

    small = {f"model.{k}": v for k, v in dict(dim=32, heads=2, pred_dim=16, pred_heads=2, depth=1,
                                                pred_depth=1).items()}  # nested: dotted names
    ov = {"suite": dict(domains=["cartpole"], videos_per_domain=2, frames_per_video=4),
          "jepa": {"train.batch_size": 4, "train.log_every": 1, "train.ckpt_every": 0, **small},
          "jepa-lora": {"train.batch_size": 4, "train.log_every": 1, "train.ckpt_every": 0,
                        "max_episodes": 2, "lora.rank": 2}}
    suite = run_stage("suite", "toy", tmp_path / "suite", {}, ov["suite"], progress=False)
    with np.load(tmp_path / "suite" / "cartpole.npz") as z:
        v = z["videos"]
    assert v.shape == (2, 4, 64, 64, 3) and v.dtype == np.uint8 and v.std() > 1  # rendered
    assert suite["frames"] == 8

    runs = []
    for k in range(2):  # same seed -> same loss curve
        s = run_stage("jepa", "toy", tmp_path / f"jepa{k}", {"suite": tmp_path / "suite"}, ov["jepa"],
                      steps=3, resume=False, progress=False)
        runs.append([json.loads(line)["loss"] for line in open(tmp_path / f"jepa{k}" / "metrics.jsonl")])
    assert runs[0] == runs[1] and len(runs[0]) == 3
    assert s["steps"] == 3 and np.isfinite(s["final_loss"]) and "l1_mask0" in s["losses"]
    assert s["effective_rank_suite"] == pytest.approx(1.0, abs=1e-3)  # 2 videos: 1 centred direction

    demos = tmp_path / "demos"
    generate_demos(demos, SyntheticConfig(image_size=64, min_steps=6, max_steps=8), episodes=4,
                   progress=False, backend=synthetic_backend())
    s = run_stage("jepa-lora", "toy", tmp_path / "lora", {"jepa": tmp_path / "jepa0", "demos": demos},
                  ov["jepa-lora"], steps=2, resume=False, progress=False)
    assert s["steps"] == 2 and s["clips_third"] > s["clips_wrist"] > 0
    assert set(s["effective_rank"]) == {"third", "wrist"}  # base and adapted, held-out clips
    assert all(1.0 - 1e-3 <= r <= 2.0 for v in s["effective_rank"].values() for r in v.values())
    assert s["trainable_params"] < sum(p.numel() for p in load_feature_extractor(tmp_path / "jepa0").encoder.parameters())
    for d in ("jepa0", "lora"):
        fx = load_feature_extractor(tmp_path / d)
        assert fx.encode(np.zeros((2, 2, 64, 64, 3), np.uint8)).shape == (2, 1, 64, 32)
    assert load_feature_extractor(tmp_path / "lora").info["kind"] == "lora"


@pytest.mark.parametrize("domains", [["../cartpole"], ["/etc/passwd"], [], "cartpole", None])
def test_suite_manifest_names_no_file_outside_the_artifact(tmp_path, domains):
    import json

    from leapbot_lite.config import ConfigError
    from leapbot_lite.jepa.suite_videos import load_suite_videos

    (tmp_path / "manifest.json").write_text(json.dumps({"domains": domains}))
    with pytest.raises(ConfigError, match="domains"):
        load_suite_videos(tmp_path)
    (tmp_path / "manifest.json").write_text('{"domains": [')
    with pytest.raises(ConfigError, match="manifest.json"):
        load_suite_videos(tmp_path)


def test_pooled_rank_counts_directions_and_leaves_the_encoder_as_it_was():
    from leapbot_lite.jepa.probes import pooled_rank
    from leapbot_lite.jepa.vit import Encoder, JEPAConfig

    torch.manual_seed(0)
    enc = Encoder(JEPAConfig(dim=32, heads=2, depth=1, pred_dim=16, pred_heads=2, pred_depth=1))
    rng = np.random.default_rng(0)
    clips = rng.integers(0, 255, (40, 2, 64, 64, 3), dtype=np.uint8)
    same = np.repeat(clips[:1], 40, 0)
    assert pooled_rank(enc, clips) > 3.0 and pooled_rank(enc, same) < 1.01  # one clip = 0 rows of spread
    assert enc.training and all(p.requires_grad for p in enc.parameters())


def test_render_domains_reset_hook_runs_before_each_videos_first_frame():
    pytest.importorskip("dm_control")
    from leapbot_lite.jepa.suite_videos import SuiteConfig, render_domain

    cfg = SuiteConfig(domains=("cartpole",), videos_per_domain=2, frames_per_video=2,
                      image_size=16)
    plain = render_domain(cfg, "cartpole", show_progress=False)
    calls = []

    def darken(physics, seed, video):
        calls.append((seed, video))
        physics.model.mat_rgba[:, :3] *= 0.2

    dark = render_domain(cfg, "cartpole", show_progress=False, on_reset=darken)
    assert calls == [(cfg.seed, 0), (cfg.seed, 1)]  # cartpole is domain 0: seed + 1000 * 0
    assert dark.shape == plain.shape and dark.mean() < plain.mean()
    assert np.array_equal(render_domain(cfg, "cartpole", show_progress=False), plain)
