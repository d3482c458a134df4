"""Stage ``demos`` config: presets per scale, overrides, validation (no simulator needed)."""

import pytest

from leapbot_lite.config import EVAL_SEED_OFFSET, ConfigError
from leapbot_lite.data.stages import EPISODES, DemoConfig
from leapbot_lite.engine.pipeline import stage_config


def config(scale, **overrides):
    return stage_config("demos", scale, **overrides)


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


def test_the_sim_version_keys_the_cache():
    from leapbot_lite import sim

    assert config("toy").sim_version == sim.SIM_VERSION == config("small").sim_version
    assert config("toy") == config("toy")  # deterministic preset, hence a stable stage key


def test_action_noise_presets_are_valid_dart_settings_and_the_paper_s_demos_are_clean():
    from leapbot_lite.config import apply_overrides
    from leapbot_lite.sim.dart import ActionNoise

    assert DemoConfig.preset("paper").action_noise is None  # the paper's demos: no noise
    for scale in ("toy", "small"):
        noise = DemoConfig.preset(scale).action_noise
        if noise is not None:  # every field must be one of ActionNoise's, with a valid value
            assert apply_overrides(ActionNoise(), noise, "action_noise.").sigma > 0
    a, b = DemoConfig.preset("small"), DemoConfig.preset("small")
    a.action_noise["sigma"] = 1.0  # each preset gets its own dict, not the module's
    assert b.action_noise != a.action_noise
