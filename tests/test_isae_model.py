"""ISAE model: shapes, standardisation buffers, loss terms, KL warm-up, gradients, input errors."""

import dataclasses
import itertools

import pytest
import torch

from leapbot_lite.config import ConfigError
from leapbot_lite.isae.model import ISAE, ISAEConfig, beta_at
from tests.isae_synthetic import structured_tokens



def tiny(**kw) -> ISAEConfig:
    base = {
        "d": 24,
        "d_z": 4,
        "width": 32,
        "heads": 4,
        "ffn": 64,
        "sigreg_slices": 32,
        "sigreg_max_rows": 256,
    }
    return ISAEConfig.preset("toy", **{**base, **kw})


def test_presets_and_paper_values():
    toy, small, paper = (ISAEConfig.preset(s) for s in ("toy", "small", "paper"))
    assert (toy.d_z, small.d_z, paper.d_z) == (8, 32, 96)
    assert (paper.enc_layers, paper.dec_layers, paper.heads, paper.ffn, paper.d) == (
        3,
        3,
        16,
        2048,
        1664,
    )
    assert paper.sigreg_slices == 1024 and paper.sigreg_knots == 17 and paper.sigreg_t_max == 3.0
    assert paper.kl_warmup_frac == 0.2
    with torch.device("meta"):  # the paper preset is only instantiated on the meta device
        m = ISAE(paper)
    n_params = sum(p.numel() for p in m.parameters())
    assert 30e6 < n_params < 80e6
    assert not any("view" in name for name, _ in m.named_parameters())  # shared across views


def test_config_validation_names_field():
    with pytest.raises(ConfigError, match="width"):
        tiny(width=30)
    with pytest.raises(ConfigError, match="d_z"):
        tiny(d_z=100)
    with pytest.raises(ConfigError, match="sigreg_input"):
        tiny(sigreg_input="x")
    with pytest.raises(ConfigError, match="ISAEConfig field"):
        ISAEConfig.preset("toy", nope=1)


def test_beta_warmup_schedule():
    assert beta_at(0, 100, 0.5) == 0.0
    assert beta_at(10, 100, 0.5) == pytest.approx(0.25)
    assert beta_at(20, 100, 0.5) == pytest.approx(0.5)
    assert beta_at(99, 100, 0.5) == pytest.approx(0.5)
    m = ISAE(tiny(beta_max=0.1))
    seen = []
    for step in range(50):
        m.on_step_start(step, 50)
        seen.append(m.beta)
    assert seen[0] == 0.0 and seen[5] == pytest.approx(0.05) and seen[10] == pytest.approx(0.1)
    assert all(b2 >= b1 for b1, b2 in itertools.pairwise(seen)) and max(seen) == pytest.approx(0.1)
    assert m.sigreg.step == 49
    assert ISAE(tiny(kl_warmup_frac=0.0, beta_max=0.3)).beta == 0.3


def test_encode_decode_shapes_and_standardisation_inside():
    torch.manual_seed(0)
    m = ISAE(tiny()).eval()
    F = structured_tokens(3, 10, 24, seed=0) * 50 + 7
    m.fit_token_stats(F)
    assert torch.allclose(m.token_mean, F.reshape(-1, 24).mean(0), atol=1e-3)
    mu, logvar = m.encode(F)
    assert mu.shape == logvar.shape == (3, 10, 4)
    F_hat = m.decode(mu)
    assert F_hat.shape == F.shape
    # decode returns raw units: its mean sits near the token mean, not near 0
    assert (F_hat.mean((0, 1)) - m.token_mean).abs().mean() < (m.token_mean.abs().mean())
    # the buffers are part of the state dict (saved with the weights)
    assert {"token_mean", "token_std"} <= set(m.state_dict())
    assert torch.equal(m(F), mu)


def test_loss_has_every_term_and_finite_gradients():
    torch.manual_seed(0)
    m = ISAE(tiny(lambda_iso=0.1, beta_max=0.01))
    F = structured_tokens(4, 12, 24, seed=1)
    m.fit_token_stats(F)
    m.on_step_start(30, 100)
    loss, met = m.loss({"tokens": F})
    for key in (
        "loss",
        "rec",
        "mse",
        "one_minus_cos",
        "cos_sim",
        "kl",
        "beta",
        "beta_kl",
        "sigreg",
        "lambda_iso_sigreg",
        "sigreg_floor",
    ):
        assert key in met and isinstance(met[key], float)
    assert met["loss"] == pytest.approx(
        met["rec"] + met["beta_kl"] + met["lambda_iso_sigreg"], rel=1e-5
    )
    assert met["rec"] == pytest.approx(met["mse"] + met["one_minus_cos"], rel=1e-5)
    loss.backward()
    grads = [p.grad for p in m.parameters() if p.requires_grad]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)


def test_no_sigreg_still_logs_the_statistic_without_gradient():
    torch.manual_seed(0)
    F = structured_tokens(2, 8, 24, seed=2)
    m0 = ISAE(tiny(lambda_iso=0.0))
    m0.fit_token_stats(F)
    _loss0, met0 = m0.loss(F)
    assert met0["sigreg"] > 0 and met0["lambda_iso_sigreg"] == 0.0
    assert met0["loss"] == pytest.approx(met0["rec"] + met0["beta_kl"], rel=1e-5)


def test_training_reduces_reconstruction_and_is_deterministic():
    def run():
        torch.manual_seed(0)
        m = ISAE(tiny(lambda_iso=0.05, beta_max=1e-3))
        F = structured_tokens(32, 8, 24, seed=3)
        m.fit_token_stats(F)
        opt = torch.optim.AdamW(m.parameters(), lr=2e-3)
        curve = []
        for step in range(40):
            m.on_step_start(step, 40)
            loss, met = m.loss(F[(step * 8) % 32 : (step * 8) % 32 + 8])
            opt.zero_grad()
            loss.backward()
            opt.step()
            curve.append(met["mse"])
        return curve

    a, b = run(), run()
    assert a == b  # same seed -> same loss curve on CPU
    assert sum(a[-5:]) / 5 < 0.6 * sum(a[:5]) / 5


def test_input_errors_name_the_field():
    m = ISAE(tiny())
    with pytest.raises(ConfigError, match=r"F.shape"):
        m.encode(torch.randn(2, 5, 23))
    with pytest.raises(ConfigError, match=r"F.shape"):
        m.encode(torch.randn(5, 24))
    bad = torch.randn(2, 5, 24)
    bad[0, 1, 2] = float("nan")
    with pytest.raises(ConfigError, match="NaN"):
        m.encode(bad)
    with pytest.raises(ConfigError, match="batch.tokens"):
        m.loss({"tokens": bad})
    with pytest.raises(ConfigError, match="z.shape"):
        m.decode(torch.randn(2, 5, 3))
    with pytest.raises(ConfigError, match="z"):
        m.decode(torch.full((1, 2, 4), float("inf")))


def test_sigreg_on_z_option():
    cfg = dataclasses.replace(tiny(), sigreg_input="z")
    m = ISAE(cfg).eval()
    F = structured_tokens(2, 8, 24, seed=4)
    _, met = m.loss(F)
    assert met["sigreg"] > 0
