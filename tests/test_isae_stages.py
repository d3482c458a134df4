"""Stage ``isae``: config routing, token extraction, build on the Trainer, load_isae, resume.

Uses a small fake feature extractor (the JEPA contract: ``encode``, ``dim``, ``grid``,
``config.frames_per_clip``) and the data layer's synthetic episodes, so it runs in seconds.
"""

import json
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from leapbot_lite.config import ConfigError
from leapbot_lite.data.demos import generate_demos
from tests.data_synthetic import SyntheticConfig, synthetic_backend
from leapbot_lite.engine.pipeline import StageContext
from leapbot_lite.isae import stages



class FakeFX:
    """2x2 patches of 2-frame clips -> 16-d nonlinear features; grid (1, 2, 2)."""

    dim = 16
    grid = (1, 2, 2)
    config = SimpleNamespace(frames_per_clip=2)

    def __init__(self):
        g = torch.Generator().manual_seed(0)
        self.w = torch.randn(6, 16, generator=g)
        self.calls = 0

    def encode(self, frames):
        self.calls += 1
        x = torch.as_tensor(np.asarray(frames)).float() / 255.0  # (b, t, H, W, 3)
        b, t, H, W, _ = x.shape
        p = x.reshape(b, t, 2, H // 2, 2, W // 2, 3).mean((3, 5))  # (b, t, 2, 2, 3)
        feat = torch.cat([p[:, 0], p[:, -1]], -1).reshape(b, 4, 6)
        return torch.tanh(feat @ self.w * 3).reshape(b, 1, 4, 16)


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    out = tmp_path_factory.mktemp("demos")
    generate_demos(
        out, SyntheticConfig(image_size=8), episodes=6, progress=False, backend=synthetic_backend()
    )
    return out


def test_config_overrides_reach_the_model():
    from leapbot_lite.engine.pipeline import stage_config

    c = stage_config("isae", "toy", **{"model.lambda_iso": 0.0, "train.steps": 7})
    assert c.model.lambda_iso == 0.0 and c.train.steps == 7
    assert stages.config("small").model.d_z == 32 and stages.config("paper").model.d_z == 96
    assert (stages.config("paper").train.steps, stages.config("paper").train.batch_size) == \
        (200_000, 256)
    with pytest.raises(ConfigError, match="isae.nope"):
        stage_config("isae", "toy", nope=1)
    with pytest.raises(ConfigError, match=r"isae\.lambda_iso: expected a field of ISAEStage"):
        stage_config("isae", "toy", lambda_iso=0.0)  # model fields live under model.
    with pytest.raises(ConfigError, match="views"):
        stage_config("isae", "toy", views=("left",))


def test_clip_starts_and_extract_tokens(demos):
    from leapbot_lite.data import EpisodeDir

    assert stages.clip_starts([5, 1], clip=2, stride=2) == [(0, 0), (0, 2), (1, 0)]
    fx = FakeFX()
    d = EpisodeDir(demos)
    tok = stages.extract_tokens(fx, d, clip_stride=3, max_clips=10, feature_batch=4, progress=False)
    assert tok.shape == (20, 4, 16)  # 10 clips x 2 views, t' * h * w = 4 tokens
    assert torch.isfinite(tok).all()
    # the views differ (third vs wrist cameras), and the order is per batch: view0 then view1
    assert not torch.allclose(tok[:4], tok[4:8])


def test_build_trains_saves_and_loads(demos, tmp_path, monkeypatch):
    from leapbot_lite import jepa

    monkeypatch.setattr(jepa, "load_feature_extractor", lambda path: FakeFX())
    from leapbot_lite.engine.pipeline import stage_config

    cfg = stage_config("isae", "toy", **{
        "model.d_z": 4, "model.width": 16, "model.heads": 2, "model.ffn": 32,
        "model.sigreg_slices": 16, "max_clips": 12, "train.steps": 12, "train.batch_size": 4,
        "train.log_every": 1, "train.ckpt_every": 6, "train.eval_every": 6,
    })
    ctx = StageContext(
        "isae",
        "toy",
        cfg,
        tmp_path / "isae",
        {"jepa-lora": tmp_path, "demos": demos},
        progress=False,
    )
    summary = stages.build(ctx)
    assert summary["steps"] == 12 and np.isfinite(summary["final_loss"])
    for term in ("mse", "one_minus_cos", "kl", "beta", "sigreg", "lambda_iso_sigreg"):
        assert term in summary["losses"]
    assert summary["losses"]["beta"] == pytest.approx(cfg.model.beta_max)  # warm-up over by the end
    assert "cos_std" in summary["reconstruction"] and "effective_rank" in summary["isotropy_eval"]
    out = tmp_path / "isae"
    assert json.loads((out / "isae_config.json").read_text())["d"] == 16  # width from the extractor
    lines = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    betas = [x["beta"] for x in lines]
    assert betas[0] == 0.0 and betas == sorted(betas)  # linear warm-up from 0
    model = stages.load_isae(out)
    toks = stages.load_or_extract_tokens(out, None, None, cfg)  # cached: no extractor needed
    mu, _logvar = model.encode(toks["eval"][:2])
    assert mu.shape == (2, 4, 4)
    assert torch.allclose(model.token_mean, toks["train"].reshape(-1, 16).mean(0), atol=1e-5)
    assert float(model.token_std.min()) > 0 and not torch.allclose(model.token_std, torch.ones(16))
    # resume of a finished run: same result, nothing retrained
    summary2 = stages.build(ctx)
    assert summary2["final_loss"] == pytest.approx(summary["final_loss"])


def test_load_isae_errors(tmp_path):
    with pytest.raises(ConfigError, match="isae_config.json"):
        stages.load_isae(tmp_path)
