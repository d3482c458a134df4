"""Isotropy diagnostics on sample sets with known answers, and the comparison table."""

import json

import pytest
import torch

from leapbot_lite.config import ConfigError
from leapbot_lite.isae import compare
from leapbot_lite.isae.isotropy import (
    condition_number,
    effective_rank,
    isotropy_report,
    projection_moments,
    sliced_wasserstein,
    spectrum,
    summary,
)
from leapbot_lite.isae.model import ISAE, ISAEConfig
from tests.isae_synthetic import structured_tokens



def gauss(n=4000, d=8, seed=0):
    return torch.randn(n, d, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)


def test_effective_rank_and_condition_number_known_cases():
    assert effective_rank(torch.ones(8)) == pytest.approx(8.0)
    assert effective_rank(torch.tensor([1.0, 0, 0, 0])) == pytest.approx(1.0)
    assert effective_rank(torch.tensor([1.0, 1.0, 0, 0])) == pytest.approx(2.0)
    assert condition_number(torch.tensor([4.0, 2.0, 1.0])) == pytest.approx(4.0)
    x = gauss()
    eig = spectrum(x)
    assert torch.all(eig[:-1] >= eig[1:])  # descending
    assert effective_rank(eig) > 7.9 and condition_number(eig) < 1.3
    aniso = x * torch.tensor([10.0, 1, 1, 1, 1, 1, 1, 0.1], dtype=torch.float64)
    e2 = spectrum(aniso)
    assert effective_rank(e2) < 3 and condition_number(e2) > 5000


def test_moments_and_sliced_wasserstein():
    x = gauss(20000, 4)
    h = x @ torch.eye(4, dtype=torch.float64)
    m = projection_moments(h)
    assert m["skew"].abs().max() < 0.1 and m["excess_kurtosis"].abs().max() < 0.15
    lap = torch.distributions.Laplace(0.0, 1.0).sample((20000, 1)).double()
    assert float(projection_moments(lap)["excess_kurtosis"][0]) == pytest.approx(3.0, abs=0.5)
    y = x[:4000]
    assert sliced_wasserstein(y, num_directions=64) < 0.06
    assert sliced_wasserstein(y + 2.0, num_directions=64) > 1.0
    assert sliced_wasserstein(y * 3.0, num_directions=64) > 1.0


def test_report_gaussian_vs_structured():
    g = isotropy_report(gauss(2048, 8))
    assert g["epps_pulley"] < 3 and abs(g["epps_pulley"] - g["epps_pulley_gaussian_ref"]) < 2
    assert g["effective_rank"] > 7.8
    toks = structured_tokens(32, 64, 16, seed=0).reshape(-1, 16)
    s = isotropy_report(toks, max_rows=2048)
    assert s["n"] == 2048 and len(s["eigenvalues"]) == 16 and len(s["std"]) == 16
    assert s["epps_pulley"] > 50 * g["epps_pulley"]
    assert (
        s["effective_rank"] < g["effective_rank"]
        and s["condition_number"] > 10 * g["condition_number"]
    )
    assert set(summary(s)) <= set(s)
    json.dumps(s)  # JSON-able


def test_report_input_errors():
    with pytest.raises(ConfigError, match="x.shape"):
        isotropy_report(torch.randn(10))
    bad = torch.randn(10, 3)
    bad[0, 0] = float("nan")
    with pytest.raises(ConfigError, match="NaN"):
        isotropy_report(bad)


def test_three_way_table_written(tmp_path):
    torch.manual_seed(0)
    cfg = ISAEConfig.preset("toy", d=16, d_z=4, width=16, heads=2, ffn=32, sigreg_slices=16)
    tokens = structured_tokens(8, 16, 16, seed=0)
    kl, sig = ISAE(cfg), ISAE(cfg)
    for m in (kl, sig):
        m.fit_token_stats(tokens)
    result = compare.three_way(tokens, kl, sig, num_directions=32)
    assert set(result["rows"]) == {compare.RAW, compare.RAW_FULL, compare.KL, compare.SIG}
    assert "cos_std" in result["rows"][compare.SIG] and "cos_std" not in result["rows"][compare.RAW]
    # raw projection keeps the average variance near 1 (orthonormal map of z-scored tokens)
    assert 0.3 < result["rows"][compare.RAW]["mean_std"] < 1.5
    v = result["verdict"]
    assert set(v) == {
        "higher_effective_rank",
        "lower_epps_pulley",
        "lower_condition_number",
        "cos_gap",
        "cos_within_0.05",
        "all",
    }
    from experiments.isae_compare import write_table

    md, js = write_table(result, tmp_path / "cmp", "cmd --x", "title")
    text = md.read_text()
    assert "cmd --x" in text and compare.SIG in text and "Verdict" in text
    assert json.loads(js.read_text())["command"] == "cmd --x"


def test_verdict_logic():
    rows = {
        compare.KL: {
            "effective_rank": 5,
            "epps_pulley": 100,
            "condition_number": 9,
            "cos_std": 0.95,
        },
        compare.SIG: {
            "effective_rank": 7,
            "epps_pulley": 3,
            "condition_number": 2,
            "cos_std": 0.91,
        },
    }
    v = compare.verdict(rows)
    assert v["all"] and v["cos_gap"] == pytest.approx(0.04)
    rows[compare.SIG]["cos_std"] = 0.85
    assert not compare.verdict(rows)["all"]


def test_random_projection_orthonormal():
    q = compare.random_projection(32, 6, seed=1)
    assert torch.allclose(q.T @ q, torch.eye(6, dtype=q.dtype), atol=1e-10)
    assert torch.equal(q, compare.random_projection(32, 6, seed=1))
