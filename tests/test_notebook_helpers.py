"""``leapbot_lite.notebook``: set-up and the source excerpts shown beside the paper's equations."""

import pytest

from leapbot_lite.config import ConfigError
from leapbot_lite.mot.flow import shift_time
from leapbot_lite.notebook import show_source
from leapbot_lite.policy.model import WorldActionModel


def _text(md) -> str:
    return getattr(md, "data", md)


def test_show_source_is_the_live_source_of_the_function():
    import inspect

    text = _text(show_source(shift_time))
    assert text.startswith("`leapbot_lite.mot.flow.shift_time`")
    assert inspect.getsource(shift_time).strip() in text


def test_show_source_starts_at_the_named_line_and_cuts():
    text = _text(show_source(WorldActionModel.loss, start="world_action_loss(", lines=2))
    body = text.split("```python\n")[1].split("\n```")[0].splitlines()
    assert "world_action_loss(" in body[0] and body[-1] == "..." and len(body) == 3
    with pytest.raises(ConfigError, match="show_source start"):
        show_source(shift_time, start="no such line")


def test_live_draws_at_once_then_on_every_change(monkeypatch):
    import ipywidgets as widgets
    import matplotlib

    matplotlib.use("Agg")
    from leapbot_lite.notebook import live

    seen = []
    slider, choice = widgets.IntSlider(value=3, min=0, max=9), widgets.Dropdown(options=["a", "b"])
    live(lambda n, name: seen.append((n, name)), n=slider, name=choice)
    assert seen == [(3, "a")] and slider.description == "n"
    slider.value = 5
    choice.value = "b"
    assert seen == [(3, "a"), (5, "a"), (5, "b")]
    with pytest.raises(ConfigError, match="live controls"):
        live(lambda n: None, n=3)


def test_the_weights_switch_and_the_studied_policy(monkeypatch):
    from leapbot_lite.notebook import PRETRAINED_ENV, pretrained_switch, study_policy
    from leapbot_lite.pretrained import bundle_dir

    monkeypatch.setenv(PRETRAINED_ENV, "small")
    assert pretrained_switch() == "small"
    assert study_policy("toy", "small") == bundle_dir("small") / "policy"
    monkeypatch.setenv(PRETRAINED_ENV, "../etc")
    with pytest.raises(ConfigError, match="plain name"):
        pretrained_switch()
    monkeypatch.setenv(PRETRAINED_ENV, "nothing_here")
    with pytest.raises(ConfigError, match="manifest.json"):
        pretrained_switch()
    monkeypatch.delenv(PRETRAINED_ENV)
    assert pretrained_switch() == ""


def test_shown_paths_are_relative_to_the_repository(tmp_path):
    from leapbot_lite.config import repo_root
    from leapbot_lite.notebook import shown

    assert shown(repo_root() / "pretrained" / "small") == "pretrained/small"
    assert shown(tmp_path) == str(tmp_path.resolve())
