"""Feature extractor: shapes for both views, batched == one at a time, no grad, artifact round trip."""

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from leapbot_lite.config import ConfigError
from leapbot_lite.jepa.features import FeatureExtractor, load_feature_extractor, save_encoder
from leapbot_lite.jepa.vit import Encoder, JEPAConfig



CFG = JEPAConfig(dim=32, depth=2, heads=2, pred_dim=16, pred_depth=1, pred_heads=2)


def frames(b, t=2, seed=0):
    return np.random.default_rng(seed).integers(0, 256, (b, t, 64, 64, 3), dtype=np.uint8)


def test_encode_shapes_views_and_batching(tmp_path):
    torch.manual_seed(0)
    save_encoder(Encoder(CFG), tmp_path, {"kind": "base"})
    fx = load_feature_extractor(tmp_path, batch_size=4)
    assert fx.dim == 32 and fx.grid == (1, 8, 8) and fx.info["kind"] == "base"
    third = frames(5, seed=1)
    z = fx.encode(third)
    assert z.shape == (5, 1, 64, 32) and z.dtype == torch.float32 and not z.requires_grad
    assert fx.encode(frames(2, t=4)).shape == (2, 2, 64, 32)  # longer clip -> more tubelets
    assert fx.encode(frames(2, t=1)).shape == (2, 1, 64, 32)  # single image -> one tubelet
    one_by_one = torch.cat([fx.encode(third[i:i + 1]) for i in range(5)])
    assert torch.allclose(z, one_by_one, atol=1e-5)  # batching (chunks of 4 + 1) changes nothing


def test_artifact_round_trip_and_errors(tmp_path):
    torch.manual_seed(0)
    enc = Encoder(CFG).eval()
    save_encoder(enc, tmp_path)
    fx = load_feature_extractor(tmp_path)
    x = frames(2)
    ref = FeatureExtractor(enc).encode(x)
    assert torch.equal(fx.encode(x), ref)
    with pytest.raises(ConfigError, match="encoder.json"):
        load_feature_extractor(tmp_path / "missing")
    with pytest.raises(ConfigError, match="dtype"):
        fx.encode(x.astype(np.float32))
    with pytest.raises(ConfigError, match="channels last"):
        fx.encode(np.ascontiguousarray(x.transpose(0, 1, 4, 2, 3)))
    with pytest.raises(ConfigError, match=r"shape\[2:4\]"):
        fx.encode(np.zeros((1, 2, 48, 48, 3), np.uint8))
    with pytest.raises(ConfigError, match="shape"):
        fx.encode(np.zeros((2, 64, 64, 3), np.uint8))


def test_bench_reports_batched_and_single_rates():
    from leapbot_lite.jepa.bench import bench_features

    r = bench_features(SimpleNamespace(scale="toy", seconds=0.2, batch=8))
    assert r["frames_per_s_batched"] > 0 and r["frames_per_s_single"] > 0
    assert r["ratio"] == pytest.approx(r["frames_per_s_batched"] / r["frames_per_s_single"], rel=0.02)
    if not torch.cuda.is_available():  # the paper's ViT-G is meta-device only on CPU
        with pytest.raises(ConfigError, match="scale"):
            bench_features(SimpleNamespace(scale="paper", seconds=0.1, batch=2))


def test_a_flipped_byte_in_a_finished_encoder_is_refused(tmp_path):
    """A stage's ``done.json`` records the sha256 of ``encoder.safetensors``; loading checks it."""
    import json

    import pytest

    from leapbot_lite.engine.checkpoint import CheckpointError
    from leapbot_lite.io import file_sha256
    from leapbot_lite.jepa.features import ENCODER_FILE, load_encoder

    save_encoder(Encoder(CFG), tmp_path, {"kind": "base"})
    w = tmp_path / ENCODER_FILE
    (tmp_path / "done.json").write_text(json.dumps({"stage": "jepa",
                                                    "sha256": {ENCODER_FILE: file_sha256(w)}}))
    load_encoder(tmp_path)  # intact: loads
    data = bytearray(w.read_bytes())
    data[-3] ^= 0x01
    w.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match=ENCODER_FILE):
        load_encoder(tmp_path)
