"""V-JEPA 2 adapter on a tiny random VJEPA2Config (offline): shapes, dtype/size/channel errors."""

import numpy as np
import pytest
import torch

from leapbot_lite.config import ConfigError

pytest.importorskip("transformers")
from leapbot_lite.jepa.vjepa2 import (CHECKPOINTS, VJEPA2FeatureExtractor,  # noqa: E402
                                      require_transformers)


def tiny_config(crop_size: int = 64, **overrides):
    """A tiny random ``VJEPA2Config`` (offline): d = 96, 2 layers, patch 16."""
    VJEPA2Config, _ = require_transformers()
    kw = dict(crop_size=crop_size, patch_size=16, tubelet_size=2, frames_per_clip=2,
              hidden_size=96, num_attention_heads=4, num_hidden_layers=2, mlp_ratio=2.0,
              pred_hidden_size=48, pred_num_attention_heads=4, pred_num_hidden_layers=1)
    kw.update(overrides)
    return VJEPA2Config(**kw)


@pytest.fixture(scope="module")
def fx():
    torch.manual_seed(0)
    return VJEPA2FeatureExtractor.from_config(tiny_config(crop_size=64), batch_size=2)


def frames(b, t, s=64):
    return np.random.default_rng(0).integers(0, 256, (b, t, s, s, 3), dtype=np.uint8)


def test_shapes_match_the_feature_extractor_interface(fx):
    assert fx.dim == 96 and fx.grid == (1, 4, 4)
    z = fx.encode(frames(3, 4))
    assert z.shape == (3, 2, 16, 96) and z.dtype == torch.float32
    assert fx.encode(frames(2, 1)).shape == (2, 1, 16, 96)  # an image is one tubelet
    # Batching in chunks of 2 gives the same tokens as one call per clip.
    x = frames(3, 2)
    assert torch.allclose(fx.encode(x), torch.cat([fx.encode(x[i:i + 1]) for i in range(3)]), atol=1e-5)
    # Same as calling transformers directly with ImageNet-normalised (B, T, C, H, W) input.
    xt = torch.from_numpy(x).permute(0, 1, 4, 2, 3).float() / 255
    mean = torch.tensor([0.485, 0.456, 0.406]).view(1, 1, 3, 1, 1)
    std = torch.tensor([0.229, 0.224, 0.225]).view(1, 1, 3, 1, 1)
    with torch.no_grad():
        ref = fx.model.get_vision_features((xt - mean) / std)
    assert torch.allclose(fx.encode(x).reshape(3, 16, 96), ref, atol=1e-5)


def test_inputs_that_do_not_fit_get_clear_errors(fx):
    with pytest.raises(ConfigError, match="dtype"):
        fx.encode(frames(1, 2).astype(np.float32))
    with pytest.raises(ConfigError, match="channels last"):
        fx.encode(np.ascontiguousarray(frames(1, 2).transpose(0, 1, 4, 2, 3)))
    with pytest.raises(ConfigError, match="crop_size"):
        fx.encode(frames(1, 2, s=96))
    with pytest.raises(ConfigError, match="tubelet"):
        fx.encode(frames(1, 3))


def test_documented_checkpoints():
    assert "facebook/vjepa2-vitg-fpc64-384" in CHECKPOINTS
    assert all(name.startswith("facebook/vjepa2-") for name in CHECKPOINTS)
