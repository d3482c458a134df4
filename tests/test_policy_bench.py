"""The throughput benchmark times the policy stage's own Trainer step, on synthetic latents or a
latents artifact, with ``--set`` overrides reaching the timed model."""

import argparse

import pytest

from leapbot_lite.config import ConfigError
from leapbot_lite.policy.bench import bench_train_throughput


def test_bench_refuses_the_paper_scale():
    with pytest.raises(ConfigError, match="paper"):
        bench_train_throughput(argparse.Namespace(scale="paper", seconds=0.1))


def test_bench_times_the_policy_stage_trainer_step(monkeypatch):
    from leapbot_lite.engine import Trainer

    calls = []
    fit = Trainer.fit

    def spy(self, *a, **k):
        calls.append((type(self.train_dataset).__name__, self.cfg.steps, self.cfg.log_every))
        return fit(self, *a, **k)

    monkeypatch.setattr(Trainer, "fit", spy)
    monkeypatch.delenv("LEAPBOT_BENCH_LATENTS", raising=False)
    out = bench_train_throughput(argparse.Namespace(scale="toy", seconds=0.2, json=True))
    assert calls == [("RepeatedWindows", 300, 10)]  # the toy stage's data path and TrainConfig
    assert out["data"] == "synthetic" and out["steps_per_s"] > 0
    assert out["samples_per_s"] == pytest.approx(out["batch_size"] * out["steps_per_s"], rel=1e-2)


def test_bench_reads_a_latents_artifact(tmp_path, monkeypatch):
    from leapbot_lite.policy.bench import synthetic_latents
    from leapbot_lite.policy.latents import LatentDataset

    lat = synthetic_latents(tmp_path / "latents", "toy", episodes=6, steps=10)
    ds = LatentDataset(lat, verify_sources=False)
    assert len(ds) == 60 and ds[9]["action_mask"].sum() == 1  # last window of an episode: padded
    monkeypatch.setenv("LEAPBOT_BENCH_LATENTS", str(lat))
    out = bench_train_throughput(argparse.Namespace(scale="toy", seconds=0.2, json=True))
    assert out["data"] == str(lat) and out["steps_timed"] >= 3


def test_bench_set_overrides_reach_the_timed_model(capsys):
    from leapbot_lite import cli

    out = bench_train_throughput(argparse.Namespace(
        scale="toy", seconds=0.2, json=True,
        overrides={"mot.patch": "[2,2]", "train.batch_size": "8"}))
    assert out["tokens"]["anchor"] == 2 * 4 * 4 and out["batch_size"] == 8  # toy: 8x8 latents
    assert out["overrides"] == {"mot.patch": "[2,2]", "train.batch_size": "8"}
    assert cli.main(["bench", "train-throughput", "--scale", "toy", "--set", "mot.bogus=1"]) == 2
    assert "mot.bogus" in capsys.readouterr().err
    assert cli.main(["bench", "inference", "--scale", "toy", "--set", "train.lr=1"]) == 2
    assert "--set" in capsys.readouterr().err
