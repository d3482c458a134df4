"""experiments.first_frame: the own-input readout is the stage's first-frame diagnostic, a
swapped input moves the readout, and bad input is one line."""

import json

import pytest
import torch

from experiments.first_frame import READOUTS, main, step0_batch, swap_errors


def test_the_own_readout_is_the_first_frame_error_and_swaps_move_it(toy_policy):
    from leapbot_lite.policy.latents import LatentDataset
    from leapbot_lite.policy.objects import first_frame_error
    from leapbot_lite.policy.stages import load_policy

    model = load_policy(toy_policy)
    model.eval()
    batch = step0_batch(model, "heldout", 10)
    r = swap_errors(model, batch, seed=3)
    held = LatentDataset(model.record["latents"]["path"],
                         episodes=model.record["split"]["heldout"]).attach_objects()
    assert r["own"]["own"] == pytest.approx(first_frame_error(model, held, 3)["first_frame_fruit_m"])
    assert r["windows"] == len(model.record["split"]["heldout"])
    # a donor's scene changes what the head reads; the toy demos all start at home, so a
    # donor's (or the median) proprio is the episode's own and changes nothing
    assert r["donor scene"] != r["own"]
    assert torch.equal(batch["proprio"], batch["proprio"][:1].expand_as(batch["proprio"]))
    assert r["donor proprio"] == r["own"] == r["median proprio"]
    assert r["fruit_distance"] > 0
    same = {k: torch.cat([v[:1], v[:1]]) for k, v in batch.items()}  # two copies of one window
    s = swap_errors(model, same, seed=3)
    for name in READOUTS:
        assert s[name]["own"] == pytest.approx(s[name]["donor"]) == pytest.approx(s["own"]["own"])
        assert s[name]["named"] == pytest.approx(s[name]["own"])  # its fruit, its own scene


def test_main_writes_both_splits(toy_policy, tmp_path, capsys):
    out = tmp_path / "ff"
    assert main(["--checkpoint", toy_policy, "--episodes", "4", "--out", str(out)]) == 0
    rec = json.loads(out.with_suffix(".json").read_text())
    assert set(rec["rows"]) == {"train", "heldout"}
    assert all(set(READOUTS) <= set(r) for r in rec["rows"].values())
    assert "| train | 4 |" in capsys.readouterr().out


def test_a_directory_that_is_not_a_policy_is_one_line_and_exit_2(tmp_path, capsys):
    out = tmp_path / "ff"
    assert main(["--checkpoint", str(tmp_path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--checkpoint" in err[0]
    assert not list(tmp_path.iterdir())
