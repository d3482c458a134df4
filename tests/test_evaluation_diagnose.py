"""The localization probe learns a position that is plainly in the tokens, and not one that is
absent; the report lists every figure."""

import torch

from leapbot_lite.evaluation.diagnose import fit_probe, write_report


def _tokens(n, informative, seed=0):
    """n scenes of 16 tokens (4x4 grid); one token per scene carries a marker; Y = its (x, y)."""
    g = torch.Generator().manual_seed(seed)
    X = torch.randn(n, 16, 4, generator=g) * 0.1
    where = torch.randint(16, (n,), generator=g)
    if informative:
        X[torch.arange(n), where, 0] += 3.0
    Y = torch.stack([(where % 4).float(), (where // 4).float()], -1)[:, None] * 0.1
    return X, Y


def test_probe_finds_a_visible_marker_and_not_an_invisible_one():
    torch.set_num_threads(1)
    X, Y = _tokens(700, informative=True)
    seen = fit_probe(X, Y, n_train=500, n_test=200, steps=400)
    assert seen["heldout_error_m"] < 0.5 * seen["mean_baseline_m"], seen
    X, Y = _tokens(700, informative=False)
    blind = fit_probe(X, Y, n_train=500, n_test=200, steps=400)
    assert blind["heldout_error_m"] > 0.8 * blind["mean_baseline_m"], blind


def test_report_lists_every_figure(tmp_path):
    sens = {"episodes": 4, "expert_spread_rad": 0.5, "policy_spread_rad": 0.1,
            "error_to_expert_rad": 0.4, "change_swapped_observation_rad": 0.02,
            "change_swapped_instruction_rad": 0.03, "expert_change_between_episodes_rad": 0.6}
    row = {"n_train": 200, "heldout_error_m": 0.15, "train_error_m": 0.02, "mean_baseline_m": 0.16}
    report = {"command": "python -m leapbot_lite.evaluation.diagnose --scale toy",
              "sensitivity": sens,
              "probe": {"view": "wrist", "n_test": 400, "results": {"isae": [row]}}}
    json_path, md_path = write_report(report, tmp_path / "diag")
    md = md_path.read_text()
    assert "0.020" in md and "0.150 (train 0.020)" in md and "200 layouts" in md
    assert json_path.exists() and "--scale toy" in md
