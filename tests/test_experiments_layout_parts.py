"""experiments.layout_parts: each part takes its objects from the perturbed draw and the rest
from the clean one; ``all`` is the axis itself; bad input is one line."""

import json

import numpy as np
import pytest

from experiments.layout_parts import (
    PARTS,
    combine,
    head_table,
    layout_part,
    main,
    object_head_errors,
    slot_offsets,
)
from leapbot_lite.sim import WorldConfig, props
from leapbot_lite.sim.layout import sample_layout

FRUITS, CONTAINERS = WorldConfig().fruits, WorldConfig().containers


def draws(seed):
    clean = sample_layout(FRUITS, CONTAINERS, np.random.default_rng(seed), 0.0, None, "slots")
    pert = sample_layout(FRUITS, CONTAINERS, np.random.default_rng(seed), 0.5,
                         np.random.default_rng(seed + 1), "slots")
    return clean, pert


@pytest.mark.parametrize("seed", range(5))
def test_each_part_takes_its_objects_from_the_perturbed_draw(seed):
    clean, pert = draws(seed)
    assert combine("all", clean, pert, FRUITS, CONTAINERS) is pert
    c = combine("containers", clean, pert, FRUITS, CONTAINERS)
    assert c["containers"] == pert["containers"] and set(c["free"]) == set(FRUITS)
    assert all(c["free"][f] == clean["free"][f] for f in FRUITS)
    f = combine("fruits", clean, pert, FRUITS, CONTAINERS)
    assert f["containers"] == clean["containers"] and set(f["free"]) == set(FRUITS)
    assert all(f["free"][k] == pert["free"][k] for k in FRUITS)
    for part, xy, yaw in (("fruit_xy", pert, clean), ("fruit_yaw", clean, pert)):
        g = combine(part, clean, pert, FRUITS, CONTAINERS)
        assert g["containers"] == clean["containers"] and set(g["free"]) == set(FRUITS)
        assert all(g["free"][k][:3] == xy["free"][k][:3] and g["free"][k][3] == yaw["free"][k][3]
                   for k in FRUITS)
    d = combine("distractors", clean, pert, FRUITS, CONTAINERS)
    assert d["containers"] == clean["containers"]
    assert all(d["free"][k] == clean["free"][k] for k in FRUITS)
    extra = set(d["free"]) - set(FRUITS)
    assert extra == set(props.DISTRACTORS) & set(pert["free"])  # each one placed
    placed = [(*clean["containers"][k][:2], props.CONTAINERS[k].radius) for k in CONTAINERS]
    placed += [(*clean["free"][k][:2], props.FRUITS[k].radius) for k in FRUITS]
    for name in extra:  # clear of every clean object, at the perturbed height and yaw
        x, y, z, yaw = d["free"][name]
        assert (z, yaw) == pert["free"][name][2:]
        assert all(np.hypot(x - px, y - py) > 0.035 + pr for px, py, pr in placed)


def test_the_perturbed_draws_hold_distractors_the_part_can_add():
    added = sum(len(set(combine("distractors", *draws(s), FRUITS, CONTAINERS)["free"])
                    - set(FRUITS)) for s in range(10))
    assert added == 20  # round(3 * 0.5) = 2 per scene


def test_slot_offsets_stay_within_the_clean_jitter_and_exceed_it_at_half_severity():
    clean = [d for s in range(20) for d in slot_offsets(draws(s)[0], FRUITS).values()]
    pert = [d for s in range(20) for d in slot_offsets(draws(s)[1], FRUITS).values()]
    assert max(clean) <= 0.02 + 1e-9
    assert max(pert) <= 0.07 + 1e-9 and np.mean(np.array(pert) > 0.04) > 0.2


def test_patch_applies_the_part_in_the_env_and_restores_the_task():
    pytest.importorskip("dm_control")
    from leapbot_lite.sim import make_env, task

    original = task.sample_layout
    cfg = WorldConfig(image_size=32)
    env = make_env(cfg, perturb={"layout": 0.5})
    clean_env = make_env(cfg)
    qpos, offsets = {}, []
    for part in ("all", "fruits"):
        with layout_part(part, offsets):
            qpos[part] = env.reset(1_000_003, images=False)["qpos"]
    assert task.sample_layout is original
    assert len(offsets) == 2 and offsets[0] == offsets[1] and set(offsets[0]) == set(FRUITS)
    axis = env.reset(1_000_003, images=False)["qpos"]
    clean = clean_env.reset(1_000_003, images=False)["qpos"]
    np.testing.assert_array_equal(qpos["all"], axis)   # "all" is the axis itself
    for c in CONTAINERS:                               # "fruits": the clean containers
        a = env.free_qadr[c]
        np.testing.assert_array_equal(qpos["fruits"][a:a + 7], clean[a:a + 7])
        assert not np.array_equal(axis[a:a + 3], clean[a:a + 3])


def test_bad_parts_are_one_line_and_exit_2(capsys, tmp_path):
    out = tmp_path / "lp"
    assert main(["--pretrained", "small", "--parts", "all,bogus", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--parts" in err[0] and "bogus" in err[0]
    assert not list(tmp_path.iterdir())
    assert set(PARTS) == {"all", "containers", "fruits", "fruit_xy", "fruit_yaw", "distractors"}


def test_the_shipped_object_head_finds_clean_fruits_and_misses_moved_ones():
    pytest.importorskip("dm_control")
    from leapbot_lite.pretrained import bundle_dir, policy_of

    ck = str(policy_of(bundle_dir("small")))
    clean = object_head_errors(ck, 6, 0.0)
    moved = object_head_errors(ck, 6, 0.5)
    err, n = clean["median_error_m"]["<= 2 cm"]
    assert n == 6 and err < 0.03                           # every clean fruit on its slot, found
    far = moved["median_error_m"][">= 4 cm"]
    assert far[1] >= 2 and far[0] > 0.05                   # a fruit moved off its slot is not
    assert sum(k for _, k in moved["median_error_m"].values()) == 6
    assert "| clean |" in head_table([clean, moved]) and "| fruit_xy |" in head_table([moved])


def test_head_only_writes_the_readout_and_no_rollout_table(tmp_path, capsys):
    pytest.importorskip("dm_control")
    out = tmp_path / "h"
    assert main(["--pretrained", "small", "--head-only", "--episodes", "2", "--out", str(out)]) == 0
    rec = json.loads(out.with_suffix(".json").read_text())
    assert rec["rows"] == [] and [h["part"] for h in rec["object_head"]] == ["clean", "fruit_xy"]
    text = out.with_suffix(".md").read_text()
    assert "| clean |" in text and "| part |" not in text
