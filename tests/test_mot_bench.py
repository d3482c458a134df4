"""``leapbot bench inference``: the figures it reports (no timing assertions here)."""

import argparse
import json

import pytest

from leapbot_lite.config import ConfigError
from leapbot_lite.mot import MoTConfig
from leapbot_lite.mot.bench import bench_inference, ideal_ratios


def test_ideal_ratio_from_token_counts():
    small = ideal_ratios(MoTConfig.preset("small"), steps=10)
    assert small["ideal_ratio"] == pytest.approx((32 + 10 * 16) / (10 * (32 + 32 + 16)))
    assert small["ideal_ratio"] < 0.25 and 0 < small["ideal_ratio_flops"] < 0.3
    toy = ideal_ratios(MoTConfig.preset("toy"), steps=10)
    assert toy["ideal_ratio"] == pytest.approx((8 + 80) / 240)
    assert ideal_ratios(MoTConfig.preset("small"), steps=1)["ideal_ratio"] > small["ideal_ratio"]


def test_bench_reports_both_paths_toy(capsys):
    args = argparse.Namespace(name="inference", scale="toy", seconds=0.2, json=True)
    out = bench_inference(args)
    json.dumps(out)  # one JSON line
    for key in ("cached_ms", "joint_ms", "ratio", "ideal_ratio", "cache_build_ms",
                "action_step_ms", "joint_step_ms"):
        assert out[key] > 0, key
    assert out["ratio"] == pytest.approx(out["cached_ms"] / out["joint_ms"], rel=1e-2)
    assert out["euler_steps"] == 10 and out["repeats"] >= 3
    with pytest.raises(ConfigError, match="scale"):
        bench_inference(argparse.Namespace(scale="paper", seconds=0.1, json=True))
