"""Evaluation in worker processes: the same episodes, successes and saved rollouts as in one
process, for the scripted expert and for the toy policy (built once in a temporary artifact
root), with one pool reused across perturbations."""

import pytest

from leapbot_lite.config import ConfigError
from leapbot_lite.evaluation.evaluate import evaluate


def _episodes(res):
    return [(e["seed"], e["success"], e["steps"], e["failure_reason"]) for e in res["per_episode"]]


def test_the_expert_gives_the_same_episodes_in_two_workers():
    from leapbot_lite.sim import Expert, WorldConfig

    world = WorldConfig.preset("toy")
    one = evaluate(Expert, world, episodes=4, seed=3, progress_bar=False)
    two = evaluate(Expert, world, episodes=4, seed=3, progress_bar=False, workers=2)
    assert _episodes(one) == _episodes(two) and len(two["per_episode"]) == 4
    with pytest.raises(ConfigError, match="workers"):
        evaluate(Expert, world, episodes=1, workers=0, progress_bar=False)


@pytest.mark.slow
def test_the_toy_policy_gives_the_same_episodes_and_rollouts_in_two_workers(toy_policy,
                                                                             tmp_path):
    from leapbot_lite.data import EpisodeDir
    from leapbot_lite.evaluation.evaluate import policy_world
    from leapbot_lite.evaluation.workers import AgentFactory, RolloutPool

    factory, world = AgentFactory(toy_policy), policy_world(toy_policy)
    one = evaluate(factory, world, episodes=3, seed=0, progress_bar=False,
                   save_dir=tmp_path / "one", save=2)
    with RolloutPool(factory, world, workers=2) as pool:
        two = evaluate(factory, world, episodes=3, seed=0, progress_bar=False,
                       save_dir=tmp_path / "two", save=2, pool=pool)
        lit = evaluate(factory, world, episodes=2, seed=0, perturb={"lighting": 0.5},
                       progress_bar=False, pool=pool)
    assert _episodes(one) == _episodes(two)
    assert one["agent"] == two["agent"] == factory(None).settings()
    alone = evaluate(factory, world, episodes=2, seed=0, perturb={"lighting": 0.5},
                     progress_bar=False)
    assert _episodes(lit) == _episodes(alone) and lit["perturbation"] == {"lighting": 0.5}
    a, b = EpisodeDir(tmp_path / "one"), EpisodeDir(tmp_path / "two")
    assert len(a) == len(b) == 2
    for i in range(2):
        ea, eb = a.episode(i), b.episode(i)
        assert (ea["actions"] == eb["actions"]).all() and (ea["third"] == eb["third"]).all()
