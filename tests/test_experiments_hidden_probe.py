"""experiments.hidden_probe: the ridge probe recovers a linear map and never fits worse than the
mean, the head's readout is the stage's first-frame diagnostic, and bad input is one line."""

import json

import pytest
import torch

from experiments.first_frame import step0_batch
from experiments.hidden_probe import (LAMBDAS, choose_lambda, hidden_probe, main, ridge_fit,
                                      ridge_predict)


def test_ridge_recovers_a_linear_map_and_a_large_penalty_predicts_the_mean():
    g = torch.Generator().manual_seed(0)
    x = torch.randn(200, 6, generator=g, dtype=torch.float64)
    a = torch.randn(6, 2, generator=g, dtype=torch.float64)
    y = x @ a + torch.tensor([0.3, -0.2], dtype=torch.float64)
    w = ridge_fit(x, y, 1e-9)
    assert torch.allclose(w[:6], a, atol=1e-6) and torch.allclose(w[6], y.mean(0) - x.mean(0) @ a)
    big = ridge_predict(ridge_fit(x, y, 1e9), x)
    assert torch.allclose(big, y.mean(0).expand_as(big), atol=1e-3)  # the bias is unpenalised
    noisy = y + 0.1 * torch.randn(y.shape, generator=g, dtype=torch.float64)
    lam = choose_lambda(x, noisy)
    assert lam in LAMBDAS
    fit = ridge_predict(ridge_fit(x, noisy, lam), x)
    assert (fit - noisy).pow(2).mean() <= (noisy.mean(0) - noisy).pow(2).mean()


def test_the_head_readout_is_the_first_frame_error(toy_policy):
    from leapbot_lite.policy.latents import LatentDataset
    from leapbot_lite.policy.objects import first_frame_error
    from leapbot_lite.policy.stages import load_policy

    model = load_policy(toy_policy)
    model.eval()
    train, held = step0_batch(model, "train", 10 ** 9), step0_batch(model, "heldout", 10 ** 9)
    n_fit = len(train["z_obs"]) - 3
    r = hidden_probe(model, train, held, n_fit, seed=3)
    assert r["fit_windows"] == n_fit and r["lambda"] in LAMBDAS
    assert r["sets"]["train, not fitted"]["windows"] == 3
    assert r["sets"]["heldout"]["windows"] == len(model.record["split"]["heldout"])
    ds = LatentDataset(model.record["latents"]["path"],
                       episodes=model.record["split"]["heldout"]).attach_objects()
    assert r["sets"]["heldout"]["head_m"] == pytest.approx(
        first_frame_error(model, ds, 3)["first_frame_fruit_m"])
    assert all(v[f"{k}{o}_m"] > 0 for v in r["sets"].values()
               for k in ("probe", "head", "mean_baseline") for o in ("", "_container"))


def test_main_writes_the_table(toy_policy, tmp_path, capsys):
    out = tmp_path / "hp"
    assert main(["--checkpoint", toy_policy, "--fit", "10", "--out", str(out)]) == 0
    rec = json.loads(out.with_suffix(".json").read_text())
    assert set(rec["sets"]) == {"train, not fitted", "heldout"}
    assert "| heldout |" in capsys.readouterr().out


@pytest.mark.parametrize("args,field", [(["--fit", "3"], "--fit"), ([], "--checkpoint")])
def test_bad_input_is_one_line_and_exit_2(toy_policy, tmp_path, capsys, args, field):
    ckpt = toy_policy if field != "--checkpoint" else str(tmp_path)
    out = tmp_path / "hp"
    assert main(["--checkpoint", ckpt, *args, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and field in err[0]
    assert not out.with_suffix(".json").exists()
