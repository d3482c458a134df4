"""experiments.probe_table: the spread of the probes over training seeds, and its --seeds check."""

import numpy as np
import pytest

from experiments.probe_table import format_seed_table, summarise_seeds
from leapbot_lite.jepa.probes import PAPER, TARGETS


def test_seed_table_reports_mean_spread_and_how_many_seeds_improve():
    def run(base, adapted):
        enc = lambda v: {k: {"mse": v} for k in TARGETS} | {"effective_rank": 20.0,  # noqa: E731
                                                           "effective_rank_mean_pool": 2.0}
        return {"base": enc(base), "adapted": enc(adapted),
                "improvement": {k: (base - adapted) / base for k in TARGETS}}
    seeds = {"0": run(0.5, 0.4), "1": run(0.5, 0.6), "2": run(0.4, 0.3)}
    summ = summarise_seeds(seeds)
    assert summ["base"]["act"]["mean"] == pytest.approx(1.4 / 3)
    assert summ["base"]["act"]["std"] == pytest.approx(np.std([0.5, 0.5, 0.4], ddof=1))
    assert summ["adapted_better"] == {k: 2 for k in TARGETS}  # seeds 0 and 2 improve
    assert summ["improvement"]["dyn"]["min"] == pytest.approx(-0.2)
    res = {"seeds": seeds, "summary": summ,
           "paper": {**PAPER, "improvement": {"act": 0.046, "dyn": 0.379, "prop": 0.285}}}
    md = format_seed_table(res)
    assert "(2/3 seeds better)" in md and "0.4667 +- 0.0577" in md and "37.9%" in md
    assert all(f"| {name} | {s} | " in md
               for name in ("Base JEPA", "+ Stage I LoRA") for s in seeds)


@pytest.mark.parametrize("seeds", ["a,b", "0,0", ""])
def test_bad_seeds_are_refused_before_anything_is_built(seeds, tmp_path, monkeypatch):
    from experiments.probe_table import main
    from leapbot_lite.config import ConfigError

    monkeypatch.setenv("LEAPBOT_ARTIFACTS", str(tmp_path))
    with pytest.raises(ConfigError, match="--seeds"):
        main(["--scale", "toy", "--seeds", seeds, "--no-progress"])
    assert list(tmp_path.iterdir()) == []


def test_a_variant_sets_the_anchor_stages_and_a_bad_one_is_refused(tmp_path, monkeypatch):
    from experiments.probe_table import anchor_overrides, main
    from leapbot_lite.config import ConfigError

    over = anchor_overrides("sigreg_anchor")
    assert set(over) == {"jepa"} and over["jepa"]["sigreg_weight"] > 0
    assert anchor_overrides(None) == {} and anchor_overrides("full") == {}
    monkeypatch.setenv("LEAPBOT_ARTIFACTS", str(tmp_path))
    with pytest.raises(ConfigError, match="--variant"):
        main(["--scale", "toy", "--variant", "nope", "--no-progress"])
    with pytest.raises(ConfigError, match="--variant"):
        main(["--scale", "toy", "--variant", "sigreg_anchor", "--demos", str(tmp_path)])
    assert list(tmp_path.iterdir()) == []
