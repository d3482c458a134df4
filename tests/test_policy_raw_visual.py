"""The paper's ablation (a) baseline: raw camera frames as the action stream's context."""

import numpy as np
import pytest
import torch

from leapbot_lite.config import ConfigError
from leapbot_lite.policy.raw_visual import (RawVisualEmbed, downsample, observation_pixels,
                                            pixel_table)
from test_policy_model import B, make_batch, make_model


def test_downsample_averages_areas():
    x = np.zeros((2, 16, 16, 3), np.uint8)
    x[:, :8, :8] = 200
    y = downsample(x, 8)
    assert y.shape == (2, 8, 8, 3) and y.dtype == np.uint8
    assert (y[:, :4, :4] == 200).all() and (y[:, 4:, :] == 0).all()
    assert downsample(x, 16) is x or np.array_equal(downsample(x, 16), x)
    with pytest.raises(ConfigError, match="frames"):
        downsample(np.zeros((10, 10, 3), np.uint8), 8)


def test_embedding_gives_one_token_per_patch_and_view():
    emb = RawVisualEmbed(16, dim=32, n_views=2)
    pix = torch.randint(0, 255, (3, 2, 16, 16, 3), dtype=torch.uint8)
    tok = emb(pix)
    assert tok.shape == (3, 2 * 4, 32) == (3, emb.pos.shape[1], 32)
    other = pix.clone()
    other[0, 1] = 0  # the wrist view of sample 0 only
    diff = (emb(other) - tok).abs().sum(-1)
    assert diff[0, 4:].gt(0).all() and diff[0, :4].eq(0).all() and diff[1:].eq(0).all()
    with pytest.raises(ConfigError, match="pixels"):
        emb(pix[:, :1])


def test_raw_visual_ablation_sees_the_frames_and_not_the_semantic_tokens():
    model = make_model(use_semantic=False, raw_visual=16)
    batch = make_batch()
    g = torch.Generator().manual_seed(0)
    batch["pixels"] = torch.randint(0, 255, (B, 2, 16, 16, 3), dtype=torch.uint8, generator=g)
    model.train()
    loss, m = model.loss(batch, generator=torch.Generator().manual_seed(0))
    loss.backward()
    assert set(m) == {"action", "total"}
    assert model.visual.patch.weight.grad.abs().sum() > 0
    model.eval()
    seed = lambda: torch.Generator().manual_seed(3)  # noqa: E731
    ctx = model.batch_context(batch)
    assert ctx["text"].shape[1] == batch["text"].shape[1] + model.visual.pos.shape[1]
    a = model.sample_normalized(batch["z_obs"], ctx, generator=seed(), steps=2)
    # the semantic latents do not reach the actions; the frames do, in both samplers
    z_other = torch.randn_like(batch["z_obs"])
    assert torch.equal(a, model.sample_normalized(z_other, ctx, generator=seed(), steps=2))
    ctx2 = model.batch_context({**batch, "pixels": 255 - batch["pixels"]})
    assert not torch.allclose(a, model.sample_normalized(batch["z_obs"], ctx2, generator=seed(),
                                                         steps=2), atol=1e-5)
    joint = model.sample_normalized(batch["z_obs"], ctx, generator=seed(), steps=2,
                                    sampler="joint")
    assert torch.allclose(a, joint, atol=1e-5)  # no-semantic mask: cached = joint
    chunk = model.predict_chunk(batch["z_obs"][0], batch["proprio"][0], "put the apple in the "
                                "bowl", steps=2, pixels=batch["pixels"][0])
    assert chunk.shape == (8, 7)
    with pytest.raises(ConfigError, match="batch.pixels"):
        model.batch_context({k: v for k, v in batch.items() if k != "pixels"})
    with pytest.raises(ConfigError, match="raw_visual"):
        make_model(raw_visual=12)


def test_pixel_table_holds_each_latent_rows_frames(tmp_path):
    from leapbot_lite.data.episodes import EpisodeDir
    from test_policy_latents import make_demos

    demos = make_demos(tmp_path, n=2)
    ep = torch.tensor([1, 0, 1]), torch.tensor([2, 0, 0])
    table = pixel_table(demos, *ep, size=4)
    assert table.shape == (3, 2, 4, 4, 3) and table.dtype == torch.uint8
    d = EpisodeDir(demos)
    for row, (e, s) in enumerate(zip(*ep)):
        frames = d.episode(int(e), keys=("third", "wrist"))
        obs = {v: frames[v][int(s)] for v in ("third", "wrist")}
        assert torch.equal(table[row], observation_pixels(obs, 4))
