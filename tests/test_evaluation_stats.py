import pytest

from leapbot_lite.config import ConfigError
from leapbot_lite.evaluation.stats import wilson_interval


def test_wilson_known_values():
    # 8/10: textbook Wilson 95% interval is about (0.490, 0.943)
    lo, hi = wilson_interval(8, 10)
    assert lo == pytest.approx(0.4902, abs=1e-3) and hi == pytest.approx(0.9433, abs=1e-3)


def test_wilson_edges_stay_in_unit_interval():
    assert wilson_interval(0, 20)[0] == 0.0 and wilson_interval(0, 20)[1] > 0.0
    assert wilson_interval(20, 20)[1] == 1.0 and wilson_interval(20, 20)[0] < 1.0
    assert wilson_interval(0, 0) == (0.0, 1.0)


def test_wilson_narrows_with_n():
    w1 = wilson_interval(40, 50)
    w2 = wilson_interval(400, 500)
    assert (w2[1] - w2[0]) < (w1[1] - w1[0])


def test_wilson_bad_input():
    with pytest.raises(ConfigError, match="successes"):
        wilson_interval(11, 10)


def test_the_perturbation_table_states_the_interval_of_its_own_episode_counts():
    from leapbot_lite.evaluation.tables import AXES, perturbation_table

    def record(n):
        ev = {f"full/perturb/{a}": {"success_rate": 0.5, "episodes": n} for a in AXES}
        return {"evaluations": ev, "config": {"perturb_level": 0.5}, "scale": "toy"}

    lo, hi = wilson_interval(25, 50)
    assert f"50 episodes: about +-{50 * (hi - lo):.0f} points" in perturbation_table(record(50))
    three = perturbation_table(record(3))
    assert "3 episodes: about +-" in three and "20 episodes" not in three
