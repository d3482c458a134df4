"""The MoT-as-probe check on real-latent-shaped data: step-0 windows are joined to the right
episode's fruit xy, the MoT learns xy that the latents show, and the report is written."""

import json

import pytest
import torch

from experiments import mot_binding as mb
from leapbot_lite.policy.latents import LatentsConfig, build_latent_dataset
from test_policy_latents import FakeFX, FakeISAE, FakeText, make_demos, make_sources


def test_first_windows_joins_each_episode_to_its_own_fruit(tmp_path, monkeypatch):
    demos = make_demos(tmp_path, n=4)
    enc, isae = make_sources(tmp_path)
    out = tmp_path / "latents"
    build_latent_dataset(demos, enc, isae, out, LatentsConfig(horizon=3, future_k=2), FakeText(),
                         show_progress=False, fx=FakeFX(), isae=FakeISAE())
    from safetensors.torch import load_file

    T = load_file(str(out / "latents.safetensors"))
    order = T["frame_episode"][T["frame_step"] == 0].tolist()

    def fake_first_frames(latents_dir):  # xy = (episode, -episode) in first_frames' order
        return {"xy": torch.tensor([[float(e), -float(e)] for e in order]), "episode": order}

    monkeypatch.setattr("experiments.binding.first_frames", fake_first_frames)
    data = mb.first_windows(out)
    assert sorted(data["episode"].tolist()) == sorted(order) and len(order) == 4
    for e, xy in zip(data["episode"].tolist(), data["xy"]):
        assert xy.tolist() == [float(e), -float(e)]
    assert data["z"].ndim == 6 and data["text"].shape[0] == 4


def synthetic(n=240, seed=0):
    """Latents whose every cell shows the target xy in its first two channels (plus noise)."""
    g = torch.Generator().manual_seed(seed)
    xy = torch.rand(n, 2, generator=g) * 0.4 - 0.2
    z = 0.3 * torch.randn(n, 2, 1, 8, 8, 32, generator=g)
    z[..., :2] += 5 * xy[:, None, None, None, None]
    meta = {"d_z": 32, "grid": [1, 8, 8], "config": {"views": ["third", "wrist"], "horizon": 16}}
    return {"z": z, "text": torch.randn(n, 16, 64, generator=g),
            "text_mask": torch.ones(n, 16, dtype=torch.bool), "xy": xy,
            "episode": torch.arange(n), "meta": meta, "text_dim": 64}


def test_mot_learns_a_readable_target_and_reports(tmp_path):
    data = synthetic()
    r = mb.mot_binding(data, steps=150, n_test=40, evals=2, show=False, depth=2)
    assert [e["step"] for e in r["log"]] == [75, 150] and r["n_train"] == 200
    assert r["log"][-1]["heldout_error_m"] < 0.5 * r["mean_baseline_m"], r
    shuffled = dict(data, xy=data["xy"][torch.randperm(len(data["xy"]))])
    blind = mb.mot_binding(shuffled, steps=150, n_test=40, evals=1, show=False, depth=2)
    assert blind["log"][-1]["heldout_error_m"] > 0.7 * blind["mean_baseline_m"], blind
    md, js = mb.write_report(r, tmp_path / "rep", "cmd")[::-1]
    assert "| 150 |" in md.read_text() and "depth=2" in md.read_text()
    assert json.loads(js.read_text())["command"] == "cmd"
    with pytest.raises(Exception, match="n_test"):
        mb.mot_binding(data, steps=2, n_test=0, show=False)
