"""One override function for every verb: ``config.apply_overrides`` (dotted paths, text coerced
by the field's annotation, errors naming the dotted field and the valid names), and every
training stage config shaped ``(model, train: TrainConfig, own fields)``."""

import dataclasses

import pytest

from leapbot_lite.config import ConfigError, apply_overrides, config_from_dict, parse_assignments


@dataclasses.dataclass
class Inner:
    lr: float = 0.1
    clip: float | None = 1.0
    betas: tuple[float, float] = (0.9, 0.95)
    name: str = "a"

    def __post_init__(self):
        if self.lr <= 0:
            raise ConfigError(f"lr: expected > 0, got {self.lr}")


@dataclasses.dataclass
class Outer:
    steps: int = 3
    flag: bool = True
    inner: Inner = dataclasses.field(default_factory=Inner)
    world: dict = dataclasses.field(default_factory=dict)


def test_text_is_coerced_by_the_field_annotation():
    c = apply_overrides(Outer(), {"steps": "7", "flag": "false", "inner.lr": "3e-4",
                                  "inner.clip": "none", "inner.betas": "[0.8, 0.9]",
                                  "inner.name": "12", "world.image_size": "32"})
    assert (c.steps, c.flag, c.inner.lr, c.inner.clip, c.inner.betas, c.inner.name) == \
        (7, False, 3e-4, None, (0.8, 0.9), "12")
    assert c.world == {"image_size": 32}
    assert apply_overrides(Outer(), {"inner.lr": 1}).inner.lr == 1.0  # an int for a float
    assert Outer().inner.lr == 0.1  # the input is not changed


def test_errors_name_the_dotted_field_and_the_valid_names():
    with pytest.raises(ConfigError, match=r"x\.inner\.mu: expected a field of Inner "
                                          r"\['betas', 'clip', 'lr', 'name'\], got 'mu'"):
        apply_overrides(Outer(), {"inner.mu": 1}, "x.")
    with pytest.raises(ConfigError, match=r"lr: expected a field of Outer"):
        apply_overrides(Outer(), {"lr": 1})  # bare nested names are not searched for
    with pytest.raises(ConfigError, match=r"steps: expected an int, got '2.5'"):
        apply_overrides(Outer(), {"steps": "2.5"})
    with pytest.raises(ConfigError, match=r"flag: expected true or false"):
        apply_overrides(Outer(), {"flag": "maybe"})
    with pytest.raises(ConfigError, match="lr: expected > 0"):  # __post_init__ runs again
        apply_overrides(Outer(), {"inner.lr": "-1"})
    with pytest.raises(ConfigError, match=r"--set: expected FIELD=VALUE"):
        parse_assignments(["steps"])
    assert parse_assignments(["a.b=1", "c= x "]) == {"a.b": "1", "c": "x"}


def test_config_from_dict_rebuilds_nested_records():
    c = config_from_dict(Outer, {"steps": 2, "inner": {"lr": 0.5, "betas": [0.1, 0.2]}})
    assert c.inner == Inner(lr=0.5, betas=(0.1, 0.2))
    with pytest.raises(ConfigError, match="nope"):
        config_from_dict(Outer, {"nope": 1})


@pytest.mark.parametrize("stage", ["jepa", "jepa-lora", "isae", "policy", "toy-regression"])
def test_every_training_stage_nests_its_train_config_once(stage):
    from leapbot_lite.engine.pipeline import stage_config
    from leapbot_lite.engine.train_config import TrainConfig

    cfg = stage_config(stage, "toy")
    assert isinstance(cfg.train, TrainConfig)
    names = {f.name for f in dataclasses.fields(cfg)}
    repeated = names & {f.name for f in dataclasses.fields(TrainConfig)}
    assert not repeated, repeated  # the training fields live in cfg.train only
    assert dataclasses.is_dataclass(getattr(cfg, "mot" if stage == "policy" else
                                            "lora" if stage == "jepa-lora" else "model"))
    assert stage_config(stage, "toy", **{"train.lr": "3e-4"}).train.lr == 3e-4


def test_reproduce_takes_dotted_stage_overrides_resolved_once(monkeypatch):
    from leapbot_lite.engine import pipeline
    from leapbot_lite.evaluation.reproduce import parse_stage_sets, resolve_variants

    sets = parse_stage_sets(["policy.train.lr=3e-4", "isae.model.d_z=4"])
    assert sets == {"policy": {"train.lr": "3e-4"}, "isae": {"model.d_z": "4"}}
    with pytest.raises(ConfigError, match=r"--set lr: expected STAGE.FIELD"):
        parse_stage_sets(["lr=1"])
    calls = []
    real = pipeline.stage_config
    monkeypatch.setattr(pipeline, "stage_config",
                        lambda stage, scale=None, **o: calls.append(stage) or real(stage, scale, **o))
    plans = resolve_variants("toy", ["full", "no_sigreg"], sets)
    assert plans["full"]["policy"].train.lr == 3e-4 and plans["full"]["isae"].model.d_z == 4
    assert plans["no_sigreg"]["isae"].model.lambda_iso == 0.0
    assert plans["no_sigreg"]["isae"].model.d_z == 4  # the run's overrides reach every variant
    assert sorted(calls) == sorted(list(plans["full"])[1:] * 2)  # each config resolved once
    n = len(calls)
    keys = {v: pipeline.stage_key("policy", "toy", configs=p) for v, p in plans.items()}
    assert len(calls) == n and keys["full"] != keys["no_sigreg"]  # keys from the resolved plan
