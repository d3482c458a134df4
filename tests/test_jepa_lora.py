"""LoRA: zero-initialised B, merge == unmerged, Stage I trains only LoRA + predictor, 7:3 views."""

import copy

import numpy as np
import pytest
import torch

from leapbot_lite.config import ConfigError
from leapbot_lite.jepa.lora import (LoRAConfig, LoRALinear, adapt_jepa, apply_lora, lora_parameter_names,
                                    merge_lora)
from leapbot_lite.jepa.model import JEPA, preprocess
from leapbot_lite.jepa.robot_frames import RobotClipDataset, load_view_frames
from leapbot_lite.jepa.vit import Encoder, JEPAConfig



CFG = JEPAConfig(dim=32, depth=2, heads=2, pred_dim=16, pred_depth=1, pred_heads=2)


def clip(b=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    return preprocess(torch.randint(0, 256, (b, 2, 64, 64, 3), dtype=torch.uint8, generator=g), CFG)


def test_lora_starts_at_the_base_and_merges_exactly():
    torch.manual_seed(0)
    base = Encoder(CFG).eval()
    ad = apply_lora(copy.deepcopy(base), LoRAConfig(rank=4, alpha=8.0)).eval()
    x = clip()
    assert torch.equal(base(x), ad(x))  # B = 0: the adapted encoder starts at the base
    names = lora_parameter_names(ad)
    assert len(names) == 2 * 2 * CFG.depth  # A and B for qkv and proj in every block
    assert all(p.requires_grad == (n in names) for n, p in ad.named_parameters())
    with torch.no_grad():
        for n, p in ad.named_parameters():
            if n.endswith("lora_B"):
                p.normal_(0, 0.05)
    unmerged = ad(x)
    assert not torch.allclose(unmerged, base(x), atol=1e-4)
    merged = merge_lora(copy.deepcopy(ad))
    assert not any(isinstance(m, LoRALinear) for m in merged.modules())
    assert torch.allclose(merged(x), unmerged, atol=1e-5)
    # The merged state dict has the base architecture's names.
    plain = Encoder(CFG)
    plain.load_state_dict(merged.state_dict())
    assert torch.allclose(plain.eval()(x), unmerged, atol=1e-5)


def test_lora_config_errors():
    with pytest.raises(ConfigError, match="rank"):
        LoRAConfig(rank=0)
    with pytest.raises(ConfigError, match="targets"):
        LoRAConfig(targets=("mlp",))
    enc = apply_lora(Encoder(CFG), LoRAConfig())
    with pytest.raises(ConfigError, match="already"):
        apply_lora(enc, LoRAConfig())


class FakeSource:
    """Stands in for data.EpisodeDir: episode(i, keys) -> third/wrist uint8 (T, 64, 64, 3)."""

    def __init__(self, n=4, T=10):
        rng = np.random.default_rng(0)
        self.eps = [{"third": rng.integers(0, 256, (T, 64, 64, 3), dtype=np.uint8),
                     "wrist": rng.integers(0, 256, (T, 64, 64, 3), dtype=np.uint8)} for _ in range(n)]

    def __len__(self):
        return len(self.eps)

    def episode(self, i, keys=None):
        return self.eps[i]


def test_robot_clips_are_third_to_wrist_seven_to_three():
    frames = load_view_frames(FakeSource(n=5, T=15), [0, 1, 2, 3, 4])
    ds = RobotClipDataset(frames, 2, (7, 3), seed=0)
    third, wrist = ds.view_counts()
    assert third == 5 * 14 and wrist == round(third * 3 / 7)
    item = ds[len(ds) - 1]
    assert item["video"].shape == (2, 64, 64, 3) and item["video"].dtype == torch.uint8
    assert item["view"] == 1
    v, e, s = ds.index[-1]
    assert torch.equal(item["video"], torch.from_numpy(frames["wrist"][e][s:s + 2]))
    with pytest.raises(ConfigError, match="ratio"):
        RobotClipDataset(frames, 2, (0, 3))


def test_stage_one_trains_only_lora_and_predictor(tmp_path):
    """Through the engine's Trainer: base weights (online and target) stay bit-identical."""
    from leapbot_lite.engine import TrainConfig, Trainer

    torch.manual_seed(0)
    model = adapt_jepa(JEPA(CFG), LoRAConfig(rank=2, alpha=4.0))
    trainable = {n for n, p in model.named_parameters() if p.requires_grad}
    assert trainable == set(f"encoder.{n}" for n in lora_parameter_names(model.encoder)) | {
        f"predictor.{n}" for n, _ in model.predictor.named_parameters()}
    before = {k: v.clone() for k, v in model.state_dict().items()}
    ds = RobotClipDataset(load_view_frames(FakeSource(n=2, T=6), [0, 1]), 2)
    tc = TrainConfig(steps=3, batch_size=4, lr=1e-2, warmup_steps=0, log_every=1)
    res = Trainer(model, ds, tc, tmp_path / "run").fit(progress=False)
    after = res.model.state_dict()
    changed = {k for k in before if not torch.equal(before[k], after[k])}
    lora_b = {k for k in changed if k.endswith("lora_B")}
    assert any(k.startswith("encoder.") for k in lora_b)  # the residuals learned something
    assert any(k.startswith("predictor.") for k in changed)
    assert all(k.endswith(("lora_A", "lora_B")) or k.startswith("predictor.") for k in changed), sorted(
        k for k in changed if not k.endswith(("lora_A", "lora_B")) and not k.startswith("predictor."))
    assert any(k.startswith("target_encoder.") and k.endswith("lora_B") for k in changed)  # EMA
    assert len(res.history) == 3 and np.isfinite(res.final_loss)
