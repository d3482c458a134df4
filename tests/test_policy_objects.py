"""The auxiliary object-position targets (policy.objects) on the real UR5 world: step 0 reads the
reset layout, the last step of a successful episode has the fruit in its container; the head's
loss and the instruction parser refuse bad input by name."""

import dataclasses

import numpy as np
import pytest
import torch

from leapbot_lite.config import ConfigError
from leapbot_lite.policy import objects

sim = pytest.importorskip("leapbot_lite.sim")


def test_named_objects_parses_fruit_and_container_and_refuses_ambiguity():
    fruits, conts = ("banana", "apple"), ("blue bowl", "basket")
    assert objects.named_objects("put the red apple in the blue bowl", fruits, conts) == (
        "apple", "blue bowl")
    with pytest.raises(ConfigError, match="instruction"):
        objects.named_objects("put the apple or the banana in the basket", fruits, conts)
    with pytest.raises(ConfigError, match="instruction"):
        objects.named_objects("put the pear in the basket", fruits, conts)


def test_object_positions_follow_the_recorded_episode(tmp_path):
    from leapbot_lite.data import EpisodeDir, generate_demos

    cfg = dataclasses.replace(sim.WorldConfig.preset("toy"), image_size=16)
    generate_demos(tmp_path, cfg, episodes=1, seed=3, progress=False)
    d = EpisodeDir(tmp_path)
    meta, T = d.meta(0), d.lengths()[0]
    assert meta["success"], meta  # the expert places the fruit: the end state is checkable
    instr = [meta["instruction"]]
    steps = torch.tensor([0, T - 1])
    xy = objects.object_positions(tmp_path, torch.zeros(2, dtype=torch.long), steps,
                                  torch.zeros(2, dtype=torch.long), instr)
    env = sim.make_env(cfg)
    env.reset(meta["seed"], images=False)
    fruit, cont = objects.named_objects(instr[0], cfg.fruits, cfg.containers)
    np.testing.assert_allclose(xy[0, :2], env.object_pose(fruit)[0][:2], atol=1e-5)
    np.testing.assert_allclose(xy[0, 2:], env.object_pose(cont)[0][:2], atol=1e-5)
    env.close()
    assert float((xy[1, :2] - xy[1, 2:]).norm()) < 0.08  # placed: fruit over its container
    assert float((xy[1, :2] - xy[0, :2]).norm()) > 0.05  # and it moved there
    with pytest.raises(ConfigError, match="step of window"):
        objects.object_positions(tmp_path, torch.zeros(1, dtype=torch.long),
                                 torch.tensor([T]), torch.zeros(1, dtype=torch.long), instr)


def test_object_loss_checks_the_target_shape_and_reports_metres():
    head = objects.ObjectHead(8)
    h = torch.randn(5, 3, 8)
    target = torch.randn(5, 4) * 0.1
    loss, terms = objects.object_loss(head, h, target)
    pred = head(h).detach() * objects.OBJ_SCALE
    assert terms["object_fruit_m"] == pytest.approx(
        float((pred[:, :2] - target[:, :2]).norm(dim=1).median()), rel=1e-5)
    assert loss.requires_grad and terms["object"] == pytest.approx(float(loss.detach()))
    with pytest.raises(ConfigError, match="obj_xy"):
        objects.object_loss(head, h, target[:, :2])
