"""The latent-to-image decoder probe: shapes, a loss that drops, the stage and its reload."""

import pytest
import torch

from leapbot_lite.config import ConfigError
from leapbot_lite.engine.pipeline import run_stage
from leapbot_lite.policy.decoder import (DecoderConfig, LatentDecoder, decode_images,
                                         load_decoder)
from test_policy_latents import make_latents


def test_decoder_shapes_and_config_checks():
    cfg = DecoderConfig(d_z=3, grid=(4, 4), image_size=16, width=16)
    assert cfg.channels == (16, 8)
    dec = LatentDecoder(cfg)
    z = torch.randn(5, 4, 4, 3)
    with torch.no_grad():
        x = dec(z)
    assert x.shape == (5, 16, 16, 3) and 0 <= float(x.min()) <= float(x.max()) <= 1
    imgs = decode_images(dec, torch.randn(2, 1, 4, 4, 3))  # (v, t', h, w, d_z)
    assert imgs.shape == (2, 1, 16, 16, 3) and imgs.dtype.name == "uint8"
    with pytest.raises(ConfigError, match="image_size"):
        DecoderConfig(grid=(4, 4), image_size=12)
    with pytest.raises(ConfigError, match="z"):
        dec(torch.randn(5, 4, 4, 2))


def test_decoder_stage_learns_the_frames_and_reloads(tmp_path):
    torch.set_num_threads(1)
    lat = make_latents(tmp_path)
    out = tmp_path / "decoder"
    s = run_stage("decoder", "toy", out, {"latents": lat}, {"train.batch_size": 8}, steps=60,
                  progress=False)
    assert s["frames"]["train"] > 0 and s["frames"]["eval"] > 0
    dec = load_decoder(out)
    assert dec.cfg.grid == (4, 4) and dec.cfg.image_size == 8 and dec.cfg.d_z == 3
    # held out, the trained decoder draws the frames far better than an untrained one
    from leapbot_lite.policy.decoder import DecoderStageConfig, frame_split
    from leapbot_lite.policy.latents import LatentDataset

    ev = frame_split(LatentDataset(lat), DecoderStageConfig.preset("toy"))["eval"]
    batch = {"z": ev.z.flatten(0, 1), "image": ev.pixels.flatten(0, 1)}
    with torch.no_grad():
        trained = float(dec.loss(batch)[0])
        untrained = float(LatentDecoder(dec.cfg).loss(batch)[0])
    assert trained == pytest.approx(s["heldout_mse"], rel=1e-5)
    assert trained < 0.5 * untrained
