"""Latent dataset: built once from demo windows through (fake) JEPA + ISAE; stale caches refused."""

import dataclasses
import json

import numpy as np
import pytest
import torch

from leapbot_lite.config import ConfigError
from leapbot_lite.data.demos import Backend, generate_demos
from tests.data_synthetic import SyntheticAgent, SyntheticConfig, SyntheticEnv, synthetic_rollout
from leapbot_lite.policy.latents import (FORMAT_VERSION, META, LatentDataset, LatentsConfig,
                                         RepeatedWindows, build_latent_dataset, read_meta)


class FakeFX:
    """JEPA stand-in: 2x2 patches of an 8x8 frame -> 16 tokens of 4 features (mean RGB + index)."""

    grid = (1, 4, 4)
    dim = 4

    def encode(self, frames):  # (b, t, H, W, 3) uint8 -> (b, 1, 16, 4)
        x = torch.as_tensor(frames).float()[:, 0]  # (b, 8, 8, 3)
        b = x.shape[0]
        p = x.reshape(b, 4, 2, 4, 2, 3).mean((2, 4)).reshape(b, 16, 3)
        idx = x[:, 0, 0, 0].reshape(b, 1, 1).expand(b, 16, 1)  # synthetic frame index
        return torch.cat([p, idx], -1)[:, None]


class FakeISAE:
    """ISAE stand-in: a fixed linear map 4 -> 3 (mu) and its pseudo-inverse as decoder."""

    def __init__(self):
        self.W = torch.arange(12, dtype=torch.float32).reshape(4, 3) / 1000

    def encode(self, F):
        mu = F @ self.W
        return mu, torch.zeros_like(mu)

    def decode(self, z):
        return z @ torch.linalg.pinv(self.W)


class FakeText:
    def __call__(self, texts):
        t = torch.stack([torch.full((3, 5), float(len(s))) for s in texts])
        return {"text": t, "text_mask": torch.ones(len(texts), 3, dtype=torch.bool)}


def make_demos(tmp_path, n=4):
    d = tmp_path / "demos"
    backend = Backend(SyntheticEnv, SyntheticAgent, synthetic_rollout)
    generate_demos(d, SyntheticConfig(image_size=8, fail_every=0), episodes=n, seed=1,
                   progress=False, backend=backend)
    return d


def make_sources(tmp_path):
    enc, isae = tmp_path / "jepa-lora-abc", tmp_path / "isae-def"
    for d, c in ((enc, {"dim": 4}), (isae, {"d_z": 3})):
        d.mkdir()
        (d / "done.json").write_text(json.dumps({"config": c}))
        (d / "model.safetensors").write_bytes(b"weights-" + d.name.encode())
    return enc, isae


def make_latents(tmp, n=4, horizon=3, future_k=2):
    """A latent dataset of ``n`` synthetic demos (fake encoders, the toy text encoder)."""
    from leapbot_lite.policy.stages import make_text_encoder

    demos = make_demos(tmp, n=n)
    enc, isae = make_sources(tmp)
    cfg = LatentsConfig(horizon=horizon, future_k=future_k)
    text, rec = make_text_encoder(cfg)
    out = tmp / "latents"
    build_latent_dataset(demos, enc, isae, out, cfg, text, show_progress=False, fx=FakeFX(),
                         isae=FakeISAE(), text_record=rec)
    return out


@pytest.fixture()
def built(tmp_path):
    demos = make_demos(tmp_path)
    enc, isae = make_sources(tmp_path)
    out = tmp_path / "latents"
    cfg = LatentsConfig(horizon=3, future_k=2)
    summary = build_latent_dataset(demos, enc, isae, out, cfg, FakeText(), show_progress=False,
                                   fx=FakeFX(), isae=FakeISAE())
    return demos, enc, isae, out, summary


def test_latents_match_direct_encoding(built):
    from leapbot_lite.data.windows import WindowDataset

    demos, enc, isae, out, summary = built
    windows = WindowDataset(demos, horizon=3, future_k=2)
    ds = LatentDataset(out)
    assert len(ds) == len(windows) == summary["n_windows"] > 0
    assert summary["grid"] == [1, 4, 4] and summary["d_z"] == 3
    fx, isa = FakeFX(), FakeISAE()
    for i in (0, 5, len(ds) - 1):
        w, item = windows[i], ds[i]
        assert item["z_obs"].shape == (2, 1, 4, 4, 3)
        for v, view in enumerate(("third", "wrist")):
            for key, zkey in ((view, "z_obs"), (f"future_{view}", "z_fut")):
                mu, _ = isa.encode(fx.encode(w[key][None, None])[:, 0])
                assert torch.allclose(item[zkey][v].reshape(16, 3), mu[0])
        assert torch.equal(item["actions"], w["actions"])
        assert torch.equal(item["action_mask"], w["action_mask"])
        assert torch.equal(item["proprio"], w["proprio"])
        assert item["text"][0, 0] == len(w["instruction"])
        assert int(item["episode"]) == w["episode"] and int(item["step"]) == w["step"]
    # padded steps exist at episode ends and are flagged
    assert not bool(ds.w["action_mask"].all())


def test_latents_episode_subset_and_meta(built):
    demos, enc, isae, out, _ = built
    meta = read_meta(out)
    assert meta["format_version"] == FORMAT_VERSION
    assert set(meta["sources"]) == {"encoder", "isae", "demos"}
    ds = LatentDataset(out, episodes=[1, 3])
    assert ds.episodes == [1, 3] and set(ds.w["episode"].tolist()) == {1, 3}
    sub = LatentDataset(out).subset([1, 3])
    assert sub.frames.data_ptr() != 0 and torch.equal(sub.w["actions"], ds.w["actions"])
    with pytest.raises(ConfigError, match="episodes"):
        LatentDataset(out, episodes=[7])
    assert not (out / "parts").exists()  # build temporaries removed


def test_repeated_windows_draw_early_windows_more_often(built):
    out = built[3]
    ds = LatentDataset(out)
    steps = ds.w["step"]
    n_early = int((steps < 3).sum())
    rep = RepeatedWindows(ds, early_steps=3, repeat=4)
    assert 0 < n_early < len(ds) and len(rep) == len(ds) + 3 * n_early
    drawn = torch.stack([rep[i]["step"] for i in range(len(rep))])
    assert int((drawn < 3).sum()) == 4 * n_early and int((drawn >= 3).sum()) == len(ds) - n_early
    assert rep.early_share == pytest.approx(4 * n_early / len(rep))
    assert torch.equal(rep[0]["actions"], ds[0]["actions"])
    assert len(RepeatedWindows(ds, early_steps=0, repeat=4)) == len(ds)
    with pytest.raises(ConfigError, match="early_repeat"):
        RepeatedWindows(ds, early_steps=3, repeat=0)


def test_stale_cache_is_refused(built):
    demos, enc, isae, out, _ = built
    (isae / "model.safetensors").write_bytes(b"retrained")  # ISAE weights changed
    with pytest.raises(ConfigError, match="stale latent cache.*isae"):
        LatentDataset(out)
    meta = json.loads((out / META).read_text())
    meta["format_version"] = FORMAT_VERSION + 1
    (out / META).write_text(json.dumps(meta))
    with pytest.raises(ConfigError, match="format_version"):
        LatentDataset(out, verify_sources=False)


def test_build_resumes_from_parts(tmp_path):
    demos = make_demos(tmp_path, n=3)
    enc, isae = make_sources(tmp_path)
    cfg = LatentsConfig(horizon=3, future_k=2)

    class CountingFX(FakeFX):
        calls = 0

        def encode(self, frames):
            CountingFX.calls += 1
            if CountingFX.calls == 3:  # die while encoding the 2nd episode's first view
                raise KeyboardInterrupt
            return super().encode(frames)

    out = tmp_path / "lat"
    with pytest.raises(KeyboardInterrupt):
        build_latent_dataset(demos, enc, isae, out, cfg, FakeText(), False, CountingFX(), FakeISAE())
    assert len(list((out / "parts").glob("episode_*.safetensors"))) == 1
    assert not (out / META).exists()
    CountingFX.calls = 10  # past the failure point
    build_latent_dataset(demos, enc, isae, out, cfg, FakeText(), False, CountingFX(), FakeISAE())
    assert CountingFX.calls == 10 + 2 * 2  # only the two missing episodes (2 views each) encoded
    ref = tmp_path / "ref"
    build_latent_dataset(demos, enc, isae, ref, cfg, FakeText(), False, FakeFX(), FakeISAE())
    a, b = LatentDataset(out), LatentDataset(ref)
    assert torch.equal(a.frames, b.frames) and torch.equal(a.w["actions"], b.w["actions"])


def test_latents_config_validation():
    with pytest.raises(ConfigError, match="horizon"):
        LatentsConfig(horizon=0)
    with pytest.raises(ConfigError, match="views"):
        LatentsConfig(views=("left",))
    with pytest.raises(ConfigError, match="latent dataset"):
        read_meta("/nonexistent-dir")


def fake_object_positions(demos_dir, episode, step, instruction_id, instructions):
    """Stands in for ``policy.objects.object_positions`` on the synthetic demos (no UR5 objects):
    a learnable function of the step and the instruction, in metres."""
    s, u = step.float(), instruction_id.float()
    return torch.stack([0.01 * s, -0.01 * s, 0.1 * u, 0.2 + 0 * s], 1)


@pytest.mark.parametrize("scale", ["toy", "small", "paper"])
def test_the_latents_config_carries_the_text_encoder_the_mot_reads(scale):
    """The instruction encoder is built from the latents stage's own config (keyed with it),
    sized as the MoT preset's text stream; no preset is re-read below the entry point."""
    from leapbot_lite.mot import MoTConfig
    from leapbot_lite.policy.stages import make_text_encoder

    cfg, mot = LatentsConfig.preset(scale), MoTConfig.preset(scale)
    assert (cfg.text_dim, cfg.text_len) == (mot.text_dim, mot.text_len)
    if scale != "paper":  # the paper's 4096-wide encoder is not built on CPU here
        enc, rec = make_text_encoder(dataclasses.replace(cfg, text_dim=24, text_len=5))
        assert rec["kwargs"]["text_dim"] == 24 and rec["kwargs"]["max_len"] == 5
        assert enc(["pick the apple"])["text"].shape[-2:] == (5, 24)
