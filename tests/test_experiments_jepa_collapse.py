"""The anti-collapse terms of experiments.jepa_collapse: what they penalise, how they are added."""

import pytest
import torch

from experiments.jepa_collapse import add_term, main, vcreg
from leapbot_lite.jepa.model import JEPA
from leapbot_lite.jepa.vit import JEPAConfig


def test_vcreg_penalises_collapsed_embeddings_not_isotropic_ones():
    g = torch.Generator().manual_seed(0)
    iso = torch.randn(4096, 16, generator=g)
    line = torch.randn(4096, 1, generator=g) * torch.ones(1, 16)  # every dimension the same
    assert vcreg(iso) < 0.3  # std about 1 everywhere, little covariance
    assert vcreg(line) > 10 * vcreg(iso)
    assert vcreg(0.1 * iso) == pytest.approx(25 * 0.9, rel=0.05)  # the variance hinge alone


@pytest.mark.parametrize("term", ["pooled-sigreg", "vcreg"])
def test_the_term_is_added_to_the_jepa_loss(term):
    cfg = JEPAConfig(dim=32, heads=2, depth=1, pred_dim=16, pred_heads=2, pred_depth=1)
    g = torch.Generator().manual_seed(1)
    batch = {"video": torch.randint(0, 255, (4, 2, 64, 64, 3), dtype=torch.uint8, generator=g)}
    torch.manual_seed(0)
    plain, _ = JEPA(cfg).loss(batch)
    torch.manual_seed(0)
    total, terms = add_term(JEPA(cfg), term, 2.0).loss(batch)
    assert terms[term] > 0 and float((total - plain).detach()) == pytest.approx(2.0 * terms[term], rel=1e-4)


def test_a_bad_term_is_one_line_and_exit_2(capsys, tmp_path):
    assert main(["--term", "bogus", "--out", str(tmp_path / "j")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--term" in err[0] and "bogus" in err[0]
    assert not (tmp_path / "j").exists()
