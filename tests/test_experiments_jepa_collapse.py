"""experiments.jepa_collapse: the anti-collapse terms (what they penalise, how they are added)
and the per-video look of the varied suite."""

import numpy as np
import pytest
import torch

from experiments.jepa_collapse import add_term, main, vary_appearance, vcreg
from leapbot_lite.jepa.model import JEPA
from leapbot_lite.jepa.vit import JEPAConfig


def test_vcreg_penalises_collapsed_embeddings_not_isotropic_ones():
    g = torch.Generator().manual_seed(0)
    iso = torch.randn(4096, 16, generator=g)
    line = torch.randn(4096, 1, generator=g) * torch.ones(1, 16)  # every dimension the same
    assert vcreg(iso) < 0.3  # std about 1 everywhere, little covariance
    assert vcreg(line) > 10 * vcreg(iso)
    assert vcreg(0.1 * iso) == pytest.approx(25 * 0.9, rel=0.05)  # the variance hinge alone


@pytest.mark.parametrize("term", ["pooled-sigreg", "pooled-sigreg-std", "vcreg"])
def test_the_term_is_added_to_the_jepa_loss(term):
    cfg = JEPAConfig(dim=32, heads=2, depth=1, pred_dim=16, pred_heads=2, pred_depth=1)
    g = torch.Generator().manual_seed(1)
    batch = {"video": torch.randint(0, 255, (4, 2, 64, 64, 3), dtype=torch.uint8, generator=g)}
    torch.manual_seed(0)
    plain, _ = JEPA(cfg).loss(batch)
    torch.manual_seed(0)
    total, terms = add_term(JEPA(cfg), term, 2.0).loss(batch)
    assert terms[term] > 0 and float((total - plain).detach()) == pytest.approx(2.0 * terms[term], rel=1e-4)


def test_the_standardised_sigreg_term_ignores_the_embedding_scale():
    cfg = JEPAConfig(dim=32, heads=2, depth=1, pred_dim=16, pred_heads=2, pred_depth=1)
    g = torch.Generator().manual_seed(1)
    batch = {"video": torch.randint(0, 255, (8, 2, 64, 64, 3), dtype=torch.uint8, generator=g)}
    vals = {}
    for term in ("pooled-sigreg", "pooled-sigreg-std"):
        for scale in (1.0, 50.0):
            torch.manual_seed(0)
            model = add_term(JEPA(cfg), term, 1.0)
            encode = model.encoder.forward
            model.encoder.forward = lambda *a, **k: scale * encode(*a, **k)
            vals[term, scale] = model.loss(batch)[1][term]
    assert vals["pooled-sigreg-std", 1.0] == pytest.approx(vals["pooled-sigreg-std", 50.0], rel=0.02)
    assert vals["pooled-sigreg", 50.0] > 2 * vals["pooled-sigreg", 1.0]


def test_a_bad_term_is_one_line_and_exit_2(capsys, tmp_path):
    assert main(["--term", "bogus", "--out", str(tmp_path / "j")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--term" in err[0] and "bogus" in err[0]
    assert not (tmp_path / "j").exists()


def test_the_varied_look_redraws_colours_sky_light_and_camera_and_is_seeded():
    pytest.importorskip("dm_control")
    from dm_control import suite

    env = suite.load("cartpole", "swingup", task_kwargs={"random": 0})
    m = env.physics.model
    keys = ("mat_rgba", "light_diffuse", "tex_data", "cam_quat")
    base = {k: getattr(m, k).copy() for k in keys}
    plain = env.physics.render(32, 32, camera_id=0)

    def look(seed, a):
        vary_appearance(env.physics, base, np.random.default_rng(seed), a, 0)
        return {k: getattr(m, k).copy() for k in keys}, env.physics.render(32, 32, camera_id=0)

    still, frame0 = look(0, 0.0)  # severity 0 keeps every array and the frame
    assert all(np.array_equal(still[k], base[k]) for k in keys)
    assert np.array_equal(frame0, plain)
    a, frame_a = look(0, 1.0)
    assert all(not np.array_equal(a[k], base[k]) for k in keys)
    assert np.abs(frame_a.astype(int) - plain).mean() > 5
    assert np.isclose(np.linalg.norm(a["cam_quat"][0]), 1.0)
    b, frame_b = look(0, 1.0)  # redrawn from base: the same seed gives the same look
    assert all(np.array_equal(a[k], b[k]) for k in keys) and np.array_equal(frame_a, frame_b)
    env.close()


def test_a_bad_suite_appearance_is_one_line_and_exit_2(capsys, tmp_path):
    assert main(["--suite-appearance", "2", "--out", str(tmp_path / "j")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--suite-appearance" in err[0] and "2" in err[0]
    assert not (tmp_path / "j").exists() and not (tmp_path / "j-suite").exists()


def test_a_demos_dir_that_is_not_an_artifact_is_one_line_and_exit_2(capsys, tmp_path):
    assert main(["--demos", str(tmp_path / "nowhere"), "--out", str(tmp_path / "j")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--demos" in err[0] and "nowhere" in err[0]
    assert not (tmp_path / "j").exists()
