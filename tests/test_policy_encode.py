"""The observation clip: the ISAE sees the same form of input at Stage II (training), in the
latent dataset (Stage III) and in the closed loop."""

import numpy as np
import pytest
import torch

from leapbot_lite.config import ConfigError
from leapbot_lite.isae.stages import clip_length, extract_tokens
from leapbot_lite.policy.encode import (clip_frames, encode_clips, encode_frames,
                                        encode_observation, history_clips)


class ClipFX:
    """JEPA stand-in reading a 2-frame clip: 4 tokens of (mean of frame 0, mean of frame 1)."""

    class config:  # noqa: N801 - mimics JEPAConfig's fields
        frames_per_clip = 2
        tubelet = 2

    grid = (1, 2, 2)
    dim = 2

    def grid_for(self, t):
        return (1, 2, 2)

    def encode(self, clips):  # (b, t, H, W, 3) uint8 -> (b, 1, 4, 2)
        x = torch.as_tensor(np.asarray(clips)).float()
        x = x.repeat(1, 2, 1, 1, 1) if x.shape[1] == 1 else x  # one frame -> one tubelet
        m = x.mean((2, 3, 4))  # (b, 2)
        return m[:, None, None, :].expand(-1, 1, 4, 2).clone()


class IdentityISAE:
    def encode(self, F):
        return F, torch.zeros_like(F)


def video(n=5):
    return np.stack([np.full((4, 4, 3), 10 * (i + 1), np.uint8) for i in range(n)])


def test_history_clips_end_at_each_step():
    v = video(4)
    c = history_clips(v, 3)
    assert c.shape == (4, 3, 4, 4, 3)
    firsts = c[:, :, 0, 0, 0].tolist()
    assert firsts == [[10, 10, 10], [10, 10, 20], [10, 20, 30], [20, 30, 40]]
    assert history_clips(v, 1)[:, 0].tolist() == v.tolist()


def test_history_clip_is_the_isae_training_form():
    fx = ClipFX()
    assert clip_frames(fx, "history") == clip_length(fx) == 2
    assert clip_frames(fx, "repeat") == 1
    with pytest.raises(ConfigError, match="obs_clip"):
        clip_frames(fx, "mean")
    # Stage II tokens of the clip starting at s equal the latent of the step s + 1 (its clip)
    v = video(5)
    tokens = extract_tokens(fx, [{"third": v, "wrist": v}], views=("third",), clip_stride=1,
                            progress=False)
    z = encode_frames(fx, IdentityISAE(), v, obs_clip="history")  # (T, 1, 2, 2, 2)
    for s in range(len(tokens)):
        assert torch.equal(tokens[s], z[s + 1].reshape(4, 2))
    # the repeated form differs wherever consecutive frames differ
    zr = encode_frames(fx, IdentityISAE(), v, obs_clip="repeat")
    assert torch.equal(zr[0], z[0]) and not torch.equal(zr[3], z[3])


def test_closed_loop_observation_matches_the_latent_dataset():
    fx, isae, v = ClipFX(), IdentityISAE(), video(5)
    z = encode_frames(fx, isae, v, obs_clip="history")
    obs = [{"third": f, "wrist": f} for f in v]
    for t in range(len(v)):
        zo = encode_observation(fx, isae, obs[t], views=("third",), previous=obs[:t])
        assert torch.equal(zo[0, 0], z[t])
    one = encode_clips(fx, isae, v[None, :1])
    assert torch.equal(encode_observation(fx, isae, obs[0], views=("third",),
                                          obs_clip="repeat")[0, 0], one[0])


def test_agent_feeds_the_clip_of_its_last_frames():
    from types import SimpleNamespace

    from leapbot_lite.evaluation.agent import WorldActionAgent

    seen = []

    class Model:
        mot_cfg = SimpleNamespace(horizon=2)
        cfg = SimpleNamespace(raw_visual=0)
        record = {"latents": {"obs_clip": "history"}}

        def execute(self, r):
            return 2

        def temperature(self, t):
            return 0.0

        def predict_chunk(self, z_obs, proprio, instruction, **kw):
            seen.append(z_obs)
            return torch.zeros(2, 7)

    class Env:
        seed = 0

        def fk_tcp(self, q):
            return np.zeros(3)

    fx, isae, v = ClipFX(), IdentityISAE(), video(5)
    agent = WorldActionAgent.from_model(Model(), fx, isae)
    assert agent.settings()["obs_clip"] == "history"
    obs = [{"third": f, "wrist": f, "proprio": np.zeros(7), "instruction": "x"} for f in v]
    agent.reset(Env(), obs[0])
    for o in obs:
        agent.act(o)
    z = encode_frames(fx, isae, v, obs_clip="history")
    assert len(seen) == 3  # chunks at steps 0, 2, 4 (R = H = 2)
    for k, t in enumerate((0, 2, 4)):
        assert torch.equal(seen[k][0], z[t]) and torch.equal(seen[k][1], z[t])
