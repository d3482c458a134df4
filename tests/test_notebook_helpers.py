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
