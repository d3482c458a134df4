"""Notebook set-up: ``from leapbot_lite.notebook import setup; scale = setup()``.

Seeds everything, keeps headless defaults (never overriding the user's ``MUJOCO_GL`` or
``MPLBACKEND``), and prints the active scale so the reader knows which numbers they see.
"""

from __future__ import annotations

import os

from leapbot_lite.config import artifacts_root, get_scale, seed_everything


def setup(seed: int = 0, scale: str | None = None) -> str:
    """Seed, pick the scale (``$LEAPBOT_SCALE``, default ``toy``) and return it."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    scale = get_scale(scale)
    seed_everything(seed)
    print(f"leapbot-lite: scale={scale!r} (set LEAPBOT_SCALE=toy|small|paper), seed={seed}, "
          f"artifacts in {artifacts_root()}")
    return scale


def show_source(obj, start: str | None = None, lines: int | None = None):
    """The library source of a function, class or method, as Markdown for a notebook cell.

    Shown from the installed package itself (``inspect.getsource``), so the excerpt beside an
    equation can never drift from the code that runs. ``start``: begin at the first line that
    contains this text (for example ``"def loss"``); ``lines``: keep at most this many lines.
    Returns an ``IPython.display.Markdown`` when IPython is present, else the text.
    """
    import inspect
    import textwrap

    from leapbot_lite.config import check

    src = textwrap.dedent(inspect.getsource(obj)).splitlines()
    if start is not None:
        hits = [i for i, line in enumerate(src) if start in line]
        check(bool(hits), "show_source start", f"text found in {obj.__qualname__}", start)
        src = textwrap.dedent("\n".join(src[hits[0]:])).splitlines()
    if lines is not None:
        check(isinstance(lines, int) and lines >= 1, "show_source lines", "an int >= 1", lines)
        src = src[:lines] + (["..."] if len(src) > lines else [])
    where = f"{inspect.getmodule(obj).__name__}.{obj.__qualname__}"
    text = f"`{where}`\n\n```python\n" + "\n".join(src) + "\n```"
    try:
        from IPython.display import Markdown
    except ImportError:  # pragma: no cover - the notebooks extra installs IPython
        return text
    return Markdown(text)
