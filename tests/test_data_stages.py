"""Stage ``demos`` config: presets per scale, overrides, validation (no simulator needed)."""

import pytest

from leapbot_lite.config import EVAL_SEED_OFFSET, ConfigError
from leapbot_lite.data.stages import EPISODES, DemoConfig, config


def test_presets():
    for scale in ("toy", "small", "paper"):
        c = DemoConfig.preset(scale)
        assert c.scale == scale and c.episodes == EPISODES[scale] and c.seed == 0
    assert 16 <= EPISODES["toy"] <= 24 and 800 <= EPISODES["small"] <= EPISODES["paper"]
    assert EPISODES["paper"] == 2000  # 50 demos x 40 LIBERO tasks


def test_overrides_and_validation():
    c = config("toy", episodes=3, seed=5, perturb={"lighting": 0.5}, world={"image_size": 32})
    assert (c.episodes, c.seed, c.perturb, c.world) == (3, 5, {"lighting": 0.5}, {"image_size": 32})
    with pytest.raises(ConfigError, match="demos.episode"):
        config("toy", episode=3)
    with pytest.raises(ConfigError, match="episodes"):
        config("toy", episodes=0)
    with pytest.raises(ConfigError, match="perturb.lighting"):
        config("toy", perturb={"lighting": 2.0})
    with pytest.raises(ConfigError, match="EVAL_SEED_OFFSET"):
        config("toy", seed=EVAL_SEED_OFFSET - 1)
    with pytest.raises(ConfigError, match="scale"):
        DemoConfig(episodes=1, scale="huge")


def test_sim_source_keys_the_cache():
    from leapbot_lite.data.stages import sim_fingerprint

    fp = sim_fingerprint()
    assert len(fp) == 12 and config("toy").sim_source == fp == config("small").sim_source
    assert config("toy") == config("toy")  # deterministic preset, hence a stable stage key
