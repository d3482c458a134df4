"""Text encoders: the offline deterministic stand-in, and T5 through transformers (offline)."""

import pytest
import torch

from leapbot_lite.config import ConfigError
from leapbot_lite.mot import MoTConfig, WorldActionMoT
from leapbot_lite.mot.text import HashTokenizer, OfflineTextEncoder, T5TextEncoder, hash_tokens


def test_offline_encoder_deterministic_and_masked():
    enc = OfflineTextEncoder(text_dim=16, max_len=6, seed=0)
    out = enc(["Pick up the red cube", "open the drawer", ""])
    assert out["text"].shape == (3, 6, 16) and out["text_mask"].shape == (3, 6)
    assert out["text_mask"].sum(1).tolist() == [5, 3, 0]
    assert torch.count_nonzero(out["text"][1, 3:]) == 0  # padding is zero
    again = OfflineTextEncoder(text_dim=16, max_len=6, seed=0)(["Pick up the red cube"])
    assert torch.equal(again["text"][0], out["text"][0])
    other = OfflineTextEncoder(text_dim=16, max_len=6, seed=1)(["Pick up the red cube"])
    assert not torch.allclose(other["text"][0], out["text"][0])
    # word identity and order matter; case and punctuation do not
    assert hash_tokens("Pick UP, the cube!", 4096) == hash_tokens("pick up the cube", 4096)
    swapped = enc(["cube red the up pick"])["text"][0]
    assert not torch.allclose(swapped, out["text"][0])
    with pytest.raises(ConfigError, match="texts"):
        enc("a string, not a list")
    with pytest.raises(ConfigError, match="text_dim"):
        OfflineTextEncoder(text_dim=0, max_len=4)


def test_offline_encoder_feeds_the_model():
    cfg = MoTConfig.preset("toy")
    model = WorldActionMoT(cfg)
    ctx = OfflineTextEncoder(cfg.text_dim, cfg.text_len)(["pick", "place the cube"])
    ctx["proprio"] = torch.zeros(2, cfg.proprio_dim)
    z = torch.randn(2, cfg.n_views, *cfg.grid, cfg.d_z)
    out = model(z, None, torch.zeros(2, cfg.horizon, cfg.action_dim), None, torch.zeros(2), ctx)
    assert out["v_a"].shape == (2, cfg.horizon, cfg.action_dim)


def test_t5_encoder_offline_tiny_random():
    transformers = pytest.importorskip("transformers")
    config = transformers.T5Config(vocab_size=64, d_model=32, d_kv=8, d_ff=64, num_layers=2,
                                   num_heads=4, dropout_rate=0.0)
    enc = T5TextEncoder.from_config(config, HashTokenizer(64), max_len=10)
    out = enc(["pick up the red cube", "open"])
    assert out["text"].shape == (2, 10, 32) and out["text_mask"].dtype == torch.bool
    assert out["text_mask"].sum(1).tolist() == [6, 2]  # words + end-of-sequence
    assert torch.count_nonzero(out["text"][1, 2:]) == 0
    assert not any(p.requires_grad for p in enc.model.parameters())  # frozen
    assert torch.equal(enc(["pick up the red cube"])["text"][0], out["text"][0])
