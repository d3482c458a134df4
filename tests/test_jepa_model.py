"""ViT encoder/predictor shapes, context-only encoding, EMA target without gradient, learning."""

import copy

import numpy as np
import pytest
import torch

from leapbot_lite.config import ConfigError
from leapbot_lite.jepa.masks import MaskConfig, sample_masks
from leapbot_lite.jepa.model import JEPA, EMAConfig, JEPAObjective, preprocess, standardise
from leapbot_lite.jepa.vit import Encoder, JEPAConfig, Predictor, gather_tokens



def tiny(**kw):
    base = dict(dim=32, depth=2, heads=2, pred_dim=16, pred_depth=1, pred_heads=2)
    base.update(kw)
    return JEPAConfig(**base)


def frames(b=4, t=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randint(0, 256, (b, t, 64, 64, 3), dtype=torch.uint8, generator=g)


@pytest.mark.parametrize("tubelet,t", [(2, 2), (1, 2), (2, 4)])
def test_encoder_and_predictor_shapes(tubelet, t):
    cfg = tiny(tubelet=tubelet, frames_per_clip=t)
    enc, pred = Encoder(cfg), Predictor(cfg)
    x = preprocess(frames(3, t), cfg)
    assert x.shape == (3, t, 3, 64, 64)
    z = enc(x)
    grid = enc.grid_for(t, 64, 64)
    assert grid == cfg.grid == (t // tubelet, 8, 8)
    assert z.shape == (3, (t // tubelet) * 64, 32)
    m = sample_masks(np.random.default_rng(0), 3, grid, MaskConfig().specs[0], MaskConfig())
    zc = enc(x, keep=m.ctx)
    assert zc.shape == (3, m.ctx.shape[1], 32)
    p = pred(zc, m.ctx, m.tgt, grid)
    assert p.shape == (3, m.tgt.shape[1], 32)


def test_only_context_tokens_enter_the_context_encoder():
    """Changing the pixels of masked-out patches must not change the context features."""
    cfg = tiny(tubelet=1, frames_per_clip=1)
    enc = Encoder(cfg).eval()
    x = preprocess(frames(1, 1), cfg)
    keep = torch.arange(0, 32)[None]  # the top half of the 8x8 grid (rows 0-3)
    y = x.clone()
    y[..., 32:, :] = torch.randn_like(y[..., 32:, :])  # rows 4-7 = patches 32..63
    assert torch.allclose(enc(x, keep=keep), enc(y, keep=keep))
    assert not torch.allclose(enc(x), enc(y), atol=1e-4)  # with all tokens it does change


def test_target_encoder_gets_no_gradient_and_follows_the_ema():
    cfg = tiny()
    model = JEPA(cfg, JEPAObjective(MaskConfig(), EMAConfig(0.9, 1.0), seed=0))
    assert not any(p.requires_grad for p in model.target_encoder.parameters())
    before = copy.deepcopy(model.target_encoder.state_dict())
    opt = torch.optim.SGD([p for p in model.parameters() if p.requires_grad], lr=0.5)
    loss, terms = model.loss({"video": frames()})
    loss.backward()
    assert all(p.grad is None for p in model.target_encoder.parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in model.encoder.parameters())
    opt.step()
    # The optimiser step alone leaves the target untouched ...
    assert all(torch.equal(before[k], v) for k, v in model.target_encoder.state_dict().items())
    online = {k: v.clone() for k, v in model.encoder.state_dict().items()}
    model.after_optimizer_step(0, 10)  # ... the EMA hook moves it: m = 0.9 + 0.1 * 1/10
    m = 0.91
    assert model.momentum == pytest.approx(m)
    for k, v in model.target_encoder.state_dict().items():
        assert torch.allclose(v, m * before[k] + (1 - m) * online[k], atol=1e-6), k
    assert set(terms) >= {"l1_mask0", "l1_mask1", "momentum"}


def test_loss_is_l1_on_layernormed_target_tokens():
    cfg = tiny()
    model = JEPA(cfg)
    x = model.inputs({"video": frames()})
    h = model.targets(x)
    assert torch.allclose(h.mean(-1), torch.zeros(h.shape[:2]), atol=1e-5)
    assert torch.allclose(h.std(-1, unbiased=False), torch.ones(h.shape[:2]), atol=1e-3)
    # Recompute the loss by hand with the same masks (seed, step) as model.loss.
    rng = np.random.default_rng([0, 0])
    from leapbot_lite.jepa.masks import sample_mask_set

    parts = sample_mask_set(rng, 4, cfg.grid, model.objective.mask)
    ref = 0
    for sl, m in parts:
        p = model.predictor(model.encoder(x[sl], keep=m.ctx), m.ctx, m.tgt, cfg.grid)
        ref = ref + (p - gather_tokens(h[sl], m.tgt)).abs().mean() / len(parts)
    loss, _ = model.loss({"video": frames()})
    assert torch.allclose(loss, ref)


def test_jepa_overfits_one_batch_and_is_deterministic():
    def run():
        torch.manual_seed(0)
        model = JEPA(tiny(), JEPAObjective(MaskConfig(), EMAConfig(0.99, 1.0)))
        opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=3e-3)
        batch = {"video": frames(4)}
        losses = []
        for step in range(15):
            model.on_step_start(step, 15)
            loss, _ = model.loss(batch)
            opt.zero_grad()
            loss.backward()
            opt.step()
            model.after_optimizer_step(step, 15)
            losses.append(loss.item())
        return losses

    a, b = run(), run()
    assert a == b
    assert np.mean(a[-3:]) < 0.9 * np.mean(a[:3]), a


def test_bad_frames_get_clear_errors():
    cfg = tiny()
    with pytest.raises(ConfigError, match="dtype"):
        preprocess(frames().float(), cfg)
    with pytest.raises(ConfigError, match="channels last"):
        preprocess(frames().permute(0, 1, 4, 2, 3).contiguous(), cfg)
    with pytest.raises(ConfigError, match=r"shape\[2:4\]"):
        preprocess(torch.zeros(1, 2, 32, 32, 3, dtype=torch.uint8), cfg)
    with pytest.raises(ConfigError, match=r"shape\[1\]"):
        preprocess(torch.zeros(1, 3, 64, 64, 3, dtype=torch.uint8), cfg)
    assert preprocess(torch.zeros(1, 1, 64, 64, 3, dtype=torch.uint8), cfg).shape[1] == 2


def test_config_validation_and_presets():
    with pytest.raises(ConfigError, match="image_size"):
        JEPAConfig(image_size=60)
    with pytest.raises(ConfigError, match="tubelet"):
        JEPAConfig(tubelet=3)
    with pytest.raises(ConfigError, match="dim"):
        JEPAConfig(dim=30, heads=4)
    p = JEPAConfig.preset("paper")
    assert (p.image_size, p.patch_size, p.dim) == (384, 16, 1664)
    assert p.grid[1] * p.grid[2] == 576  # appendix: 576 tokens per frame
    with torch.device("meta"):
        enc = Encoder(p)
    n = sum(q.numel() for q in enc.parameters())
    assert 1.5e9 < n < 2.2e9  # ViT-G: ~1.9 B parameters


def test_jepa_target_update_is_the_engine_ema():
    """One EMA update in the package: the JEPA target and the trainer's EMA agree bit for bit."""
    from leapbot_lite.engine import optim
    from leapbot_lite.jepa import model as jepa_model

    assert jepa_model.ema_step is optim.ema_step
    torch.manual_seed(0)
    online = Encoder(tiny())
    target = copy.deepcopy(online)
    shadow = optim.EMA(target, 0.9)
    for _ in range(3):
        with torch.no_grad():
            for p in online.parameters():
                p.add_(torch.randn_like(p))
        jepa_model.ema_update(target, online, 0.9)
        shadow.update(online)
    for k, v in target.named_parameters():
        assert torch.equal(shadow.state_dict()[k], v), k


def test_pooled_sigreg_is_scale_free_and_added_only_when_weighted():
    cfg = tiny()
    torch.manual_seed(0)
    off = JEPA(cfg, JEPAObjective())
    torch.manual_seed(0)
    on = JEPA(cfg, JEPAObjective(sigreg_weight=0.5))
    assert not hasattr(off, "sigreg") and off.state_dict().keys() == on.state_dict().keys()
    batch = {"video": frames(8)}
    l_off, t_off = off.loss(batch)
    l_on, t_on = on.loss(batch)
    assert "pooled_sigreg" not in t_off and t_on["pooled_sigreg"] > 0
    expected = float(l_off.detach()) + 0.5 * t_on["pooled_sigreg"]
    assert float(l_on.detach()) == pytest.approx(expected, rel=1e-5)
    (l_on - l_off).backward()  # the term alone reaches the context encoder
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in on.encoder.parameters())
    z = torch.randn(64, 16, generator=torch.Generator().manual_seed(1))
    same = [on.sigreg(standardise(a * z + b), step=3) for a, b in ((1, 0), (100, 7), (0.3, -2))]
    assert torch.allclose(torch.stack(same), same[0].expand(3), rtol=1e-3)
    collapsed = z[:, :1] * torch.ones(1, 16) + 1e-3 * z  # one direction: far from isotropic
    assert on.sigreg(standardise(collapsed), step=3) > 3 * on.sigreg(standardise(z), step=3)
