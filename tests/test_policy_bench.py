"""Factorised asymmetric attention equals the joint masked form (outputs and gradients), and the
throughput benchmark reports both forms from one run."""

import argparse

import pytest
import torch

from leapbot_lite.config import ConfigError
from leapbot_lite.mot import MoTConfig, WorldActionMoT
from leapbot_lite.mot.masks import build_mask
from leapbot_lite.mot.model import jitter_parameters_
from leapbot_lite.mot.synthetic import synthetic_inputs
from leapbot_lite.policy.attention import factorised, factorised_attention
from leapbot_lite.policy.bench import bench_train_throughput



@pytest.mark.parametrize("variant", ["paper", "parity"])
def test_factorised_forward_and_grads_equal_joint(variant):
    cfg = MoTConfig.preset("toy")
    cfg.mask_variant = variant
    torch.manual_seed(0)
    mot = jitter_parameters_(WorldActionMoT(cfg), std=0.05, seed=3)
    x = synthetic_inputs(cfg, batch=2, seed=1)
    t = torch.tensor([0.3, 0.8])
    a_t = torch.randn(2, cfg.horizon, cfg.action_dim)

    def run():
        mot.zero_grad(set_to_none=True)
        out = mot(x["z_obs"], x["z_fut"], a_t, t, t, x["context"])
        (out["v_a"].square().sum() + out["v_s"].square().sum()).backward()
        return out, {n: p.grad.clone() for n, p in mot.named_parameters() if p.grad is not None}

    ref, gref = run()
    with factorised(mot):
        fac, gfac = run()
    for k in ("v_a", "v_s", "z_future_hat"):
        assert torch.allclose(ref[k], fac[k], atol=1e-6), k
    assert gref.keys() == gfac.keys()
    for n in gref:
        assert torch.allclose(gref[n], gfac[n], atol=1e-5, rtol=1e-4), n
    assert "forward" not in mot.blocks[0].__dict__  # joint form restored


def test_factorised_attention_rejects_a_mask_that_leaks_actions():
    M, _ = build_mask("paper", 4, 0, 3)
    M = M.clone()
    M[0, 5] = True
    q = torch.randn(1, 2, 4, 8)
    qa = torch.randn(1, 2, 3, 8)
    with pytest.raises(ConfigError, match="semantic queries"):
        factorised_attention(q, q, q, qa, qa, qa, M)


def test_bench_reports_both_forms_from_one_run():
    args = argparse.Namespace(scale="toy", seconds=0.2, json=True)
    out = bench_train_throughput(args)
    assert out["joint_samples_per_s"] > 0 and out["factorised_samples_per_s"] > 0
    assert out["ratio"] == pytest.approx(out["factorised_samples_per_s"] / out["joint_samples_per_s"],
                                         rel=1e-2)
    assert out["max_abs_diff_loss"] < 1e-5 and out["max_abs_diff_grad"] < 1e-4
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
    assert out["joint_samples_per_s"] == pytest.approx(out["batch_size"] * out["steps_per_s"],
                                                       rel=1e-2)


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
