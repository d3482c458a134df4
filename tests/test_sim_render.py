"""Renderers: the one-pass two-view renderer draws exactly what a per-camera renderer draws;
fast and pretty modes differ (shadows/reflections); bad sizes are rejected by name."""

import numpy as np
import pytest

from leapbot_lite.config import ConfigError
from leapbot_lite.sim.render import CameraRenderer, MultiViewRenderer
from leapbot_lite.sim.task import WorldConfig, make_env


@pytest.fixture(scope="module")
def env():
    e = make_env(WorldConfig.preset("toy"))
    e.reset(4)
    return e


def test_multiview_matches_single_camera_renderer(env):
    multi = MultiViewRenderer(env.model, 64, "fast").render(env.data)
    single = CameraRenderer(env.model, 64, 64, "fast")
    for cam in ("third", "wrist"):
        ref = single.render(env.data, cam)
        assert multi[cam].shape == (64, 64, 3)
        assert np.abs(multi[cam].astype(int) - ref).mean() < 1.0, cam


def test_observation_is_the_fast_render(env):
    obs = env.observation()
    views = MultiViewRenderer(env.model, 64, "fast").render(env.data)
    np.testing.assert_array_equal(obs["third"], views["third"])


def test_pretty_mode_differs_from_fast(env):
    fast = CameraRenderer(env.model, 96, 96, "fast").render(env.data, "third")
    pretty = env.render("third", size=96, mode="pretty")
    assert pretty.shape == (96, 96, 3)
    assert np.abs(fast.astype(int) - pretty).mean() > 1.0   # shadows, reflections, finer meshes


def test_sizes_validated(env):
    with pytest.raises(ConfigError, match="size"):
        MultiViewRenderer(env.model, 4000)
    with pytest.raises(ConfigError, match="camera"):
        CameraRenderer(env.model, 64, cameras=("nope",))
    with pytest.raises(ConfigError, match="render_mode"):
        CameraRenderer(env.model, 64, mode="ugly")


def test_image_size_is_configurable():
    env = make_env(WorldConfig(image_size=32))
    obs = env.reset(0)
    assert obs["third"].shape == (32, 32, 3) and obs["wrist"].shape == (32, 32, 3)
