import os

import numpy as np
import pytest
import torch

from leapbot_lite.config import (
    ConfigError,
    config_hash,
    diff_configs,
    get_scale,
    repo_root,
    seed_everything,
)
from leapbot_lite.io import atomic_write_json


def test_scale_switch(monkeypatch):
    monkeypatch.setenv("LEAPBOT_SCALE", "small")
    assert get_scale() == "small"
    assert get_scale("paper") == "paper"
    monkeypatch.setenv("LEAPBOT_SCALE", "huge")
    with pytest.raises(ConfigError, match="LEAPBOT_SCALE.*huge"):
        get_scale()


def test_seed_everything_repeats():
    seed_everything(3)
    a = (np.random.rand(3), torch.rand(3))
    seed_everything(3)
    b = (np.random.rand(3), torch.rand(3))
    assert np.array_equal(a[0], b[0]) and torch.equal(a[1], b[1])
    with pytest.raises(ConfigError, match="seed"):
        seed_everything(-1)


def test_config_hash_and_diff():
    assert config_hash({"a": 1, "b": 2}) == config_hash({"b": 2, "a": 1})
    assert config_hash({"a": 1}) != config_hash({"a": 2})
    assert diff_configs({"a": 1, "n": {"x": 1}}, {"a": 1, "n": {"x": 2}}) == ["n.x: 1 != 2"]


def test_atomic_write_leaves_no_temp(tmp_path):
    atomic_write_json(tmp_path / "x.json", {"k": 1})
    assert [p.name for p in tmp_path.iterdir()] == ["x.json"]


def test_repo_root_has_pyproject():
    assert (repo_root() / "pyproject.toml").exists()
    assert os.environ["MUJOCO_GL"]  # set by the library unless the user chose one

