"""A small live loss plot for notebooks, fed by the Trainer's logged metrics.

Static, from a finished run (``metrics.jsonl``, a run directory, or ``TrainResult.history``)::

    from leapbot_lite.engine.live_plot import plot_metrics
    fig = plot_metrics(artifact_dir)                       # loss + every eval/ curve

Live, while any Trainer runs (also inside ``ensure(...)``)::

    from leapbot_lite.engine.live_plot import live_loss_plot
    with live_loss_plot():
        path = ensure("isae")

In a Jupyter kernel the figure is displayed once and redrawn in place (``IPython.display``
handle, throttled to ``min_interval_s``); elsewhere (scripts, tests, ``nbmake`` without a
display) the live plot only collects the points and draws nothing, quietly.
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Iterable, Iterator
from pathlib import Path

from leapbot_lite.engine import trainer as _trainer


def in_notebook() -> bool:
    """True inside a Jupyter (ZMQ) kernel."""
    try:
        from IPython import get_ipython
    except ImportError:
        return False
    shell = get_ipython()
    return shell is not None and type(shell).__name__ == "ZMQInteractiveShell"


def _history(source) -> list[dict]:
    if isinstance(source, (str, os.PathLike)):
        path = Path(source)
        return _trainer.read_metrics(path / "metrics.jsonl" if path.is_dir() else path)
    return list(source)


def default_keys(history: Iterable[dict]) -> list[str]:
    keys: list[str] = []
    for rec in history:
        for k in rec:
            if (k == "loss" or k.startswith("eval/loss")) and k not in keys:
                keys.append(k)
    return keys


def plot_metrics(
    source, keys: list[str] | None = None, ax=None, logy: bool = True, title: str = ""
):
    """Plot ``keys`` (default: ``loss`` and ``eval/loss``) against the step; returns the figure."""
    import matplotlib.pyplot as plt

    history = _history(source)
    keys = keys or default_keys(history)
    if ax is None:
        fig, ax = plt.subplots(figsize=(6, 3.2))
    else:
        fig = ax.figure
    ax.clear()
    for k in keys:
        pts = [(h["step"], h[k]) for h in history if k in h]
        if pts:
            xs, ys = zip(*pts)
            ax.plot(
                xs,
                ys,
                marker="o" if len(pts) < 30 or k.startswith("eval/") else None,
                markersize=3,
                label=k,
            )
    positive = all(h[k] > 0 for h in history for k in keys if k in h)
    if logy and positive and any(k in h for h in history for k in keys):
        ax.set_yscale("log")
    ax.set_xlabel("optimiser step")
    ax.set_ylabel("loss")
    if title:
        ax.set_title(title)
    if keys:
        ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


class LivePlot:
    """Collects logged records (per run directory) and redraws one figure in place."""

    def __init__(
        self,
        keys: list[str] | None = None,
        min_interval_s: float = 0.5,
        display: bool | None = None,
    ):
        self.keys, self.min_interval_s = keys, min_interval_s
        self.display = in_notebook() if display is None else display
        self.runs: dict[str, list[dict]] = {}
        self._fig = self._ax = self._handle = None
        self._last_draw = 0.0

    def update(self, out_dir, record: dict) -> None:
        """Trainer log listener: add ``record`` of the run in ``out_dir``; maybe redraw."""
        self.runs.setdefault(Path(out_dir).name, []).append(dict(record))
        if self.display and time.monotonic() - self._last_draw >= self.min_interval_s:
            self.draw()

    def draw(self):
        """Redraw now (returns the figure, also outside notebooks)."""
        import matplotlib.pyplot as plt

        name, history = next(reversed(self.runs.items())) if self.runs else ("", [])
        if self._fig is None:
            self._fig, self._ax = plt.subplots(figsize=(6, 3.2))
            plt.close(self._fig)  # shown through the display handle, not by the backend
        plot_metrics(history, self.keys, ax=self._ax, title=name)
        if self.display:
            from IPython.display import display

            if self._handle is None:
                self._handle = display(self._fig, display_id=True)
            else:
                self._handle.update(self._fig)
        self._last_draw = time.monotonic()
        return self._fig


@contextlib.contextmanager
def live_loss_plot(
    keys: list[str] | None = None, min_interval_s: float = 0.5, display: bool | None = None
) -> Iterator[LivePlot]:
    """Show a live loss plot for every Trainer that runs inside the block."""
    plot = LivePlot(keys, min_interval_s, display)
    _trainer.LOG_LISTENERS.append(plot.update)
    try:
        yield plot
    finally:
        _trainer.LOG_LISTENERS.remove(plot.update)
        if plot.display and plot.runs:
            plot.draw()  # final state
