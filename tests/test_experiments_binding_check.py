"""Synthetic named-object check of the MoT: scenes are what they claim; runs are deterministic."""

import json

import pytest
import torch

from leapbot_lite.config import ConfigError
from leapbot_lite.mot import MoTConfig
from experiments.binding_check import SCALE, BindingScenes, binding_check, main


@pytest.mark.parametrize("named", [True, False])
def test_scenes_put_the_named_code_at_the_target_cell(named):
    cfg = MoTConfig.preset("small")  # d_z = 32: a code stands far above the noise
    t, h, w = cfg.grid
    scenes = BindingScenes(cfg, n_objects=3, named=named, seed=0)
    b = scenes.sample(64, torch.Generator().manual_seed(1))
    assert b["z"].shape == (64, cfg.n_views, t, h, w, cfg.d_z)
    col = ((b["xy"][:, 0] + 1) / 2 * (w - 1)).round().long()
    row = ((b["xy"][:, 1] + 1) / 2 * (h - 1)).round().long()
    z0 = b["z"][:, 0, 0]                                               # (64, h, w, d_z)
    hit = z0[torch.arange(64), row, col]                               # the target cell
    score = torch.einsum("bhwd,kd->bkhw", z0, scenes.codes)            # each code everywhere
    named_score = score[torch.arange(64), b["name"]]                   # (64, h, w)
    assert torch.equal(named_score.flatten(1).argmax(1), row * w + col)
    # the named code is the strongest at its cell; other codes appear only if named=True
    others = [(score[i, k] > 0.5 * (scenes.codes[k] @ scenes.codes[k])).sum().item()
              for i in range(64) for k in range(3) if k != int(b["name"][i])]
    assert (sum(others) == 2 * 64) if named else (sum(others) == 0)
    want = SCALE * b["xy"][:, None].expand(-1, cfg.horizon, -1)
    assert torch.allclose(b["actions"][:, :, :2], want)
    assert hit.shape == (64, cfg.d_z)
    assert torch.equal(b["context"]["text"][0], scenes.text[b["name"][0]])


def test_check_is_deterministic_and_reports_every_eval(tmp_path):
    kw = dict(scale="toy", steps=6, evals=2, show=False)
    a, b = binding_check(**kw), binding_check(**kw)
    assert a == b and [e["step"] for e in a["log"]] == [3, 6]
    assert 0 < a["mean_baseline"] < 1.5
    r = binding_check(scale="toy", steps=4, evals=1, loss="regression", named=False, show=False)
    assert r["log"][0]["heldout_error"] > 0
    with pytest.raises(ConfigError, match="loss"):
        binding_check(scale="toy", steps=2, loss="mse")
    with pytest.raises(ConfigError, match="n_objects"):
        BindingScenes(MoTConfig.preset("toy"), n_objects=9)
    out = tmp_path / "bind"
    assert main(["--scale", "toy", "--steps", "4", "--out", str(out)]) == 0
    rep = json.loads((tmp_path / "bind.json").read_text())
    assert len(rep["runs"]) == 2 and "| flow, named of 4 |" in (tmp_path / "bind.md").read_text()


def test_plain_transformer_reference_reads_text_and_scene():
    from experiments.binding_check import PlainTransformer

    cfg = MoTConfig.preset("toy")
    scenes = BindingScenes(cfg, n_objects=2, named=True, seed=0)
    b = scenes.sample(3, torch.Generator().manual_seed(0))
    model = PlainTransformer(cfg).eval()
    out = model(b["z"], b["context"])
    assert out.shape == (3, cfg.horizon, cfg.action_dim)
    other = dict(b["context"], text=torch.roll(b["context"]["text"], 1, 0),
                 text_mask=torch.roll(b["context"]["text_mask"], 1, 0))
    assert not torch.allclose(model(b["z"], other), out)                  # the text matters
    assert not torch.allclose(model(torch.roll(b["z"], 1, 0), b["context"]), out)  # the scene too
    padded = dict(b["context"], text=b["context"]["text"].clone())
    padded["text"][~b["context"]["text_mask"]] = 7.0                       # masked tokens are
    assert torch.allclose(model(b["z"], padded), out, atol=1e-5)           # never read


def test_cli_objects_and_mot_overrides(tmp_path):
    out = tmp_path / "ref"
    argv = ["--scale", "toy", "--steps", "3", "--evals", "1", "--objects", "1", "--runs",
            "transformer:one,regression:one", "--set", "depth=1", "--set", "shift=2",
            "--out", str(out)]
    assert main(argv) == 0
    rep = json.loads((tmp_path / "ref.json").read_text())
    assert [r["loss"] for r in rep["runs"]] == ["transformer", "regression"]
    assert all(r["n_objects"] == 1 and r["mot_fields"] == {"depth": 1, "shift": 2.0}
               for r in rep["runs"])
    assert "| transformer, one object, 1 codes, depth=1, shift=2.0 |" in (
        tmp_path / "ref.md").read_text()
    with pytest.raises(ConfigError, match="a field of MoTConfig"):
        main(["--scale", "toy", "--steps", "1", "--set", "nope=1", "--out", str(out)])
    with pytest.raises(ConfigError, match="shift"):
        main(["--scale", "toy", "--steps", "1", "--set", "shift=-1", "--out", str(out)])
