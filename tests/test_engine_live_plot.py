"""Live loss plot: collects Trainer logs, redraws in place in notebooks, quiet elsewhere."""

import matplotlib

matplotlib.use("Agg")

import torch

from leapbot_lite.engine import TrainConfig, Trainer
from leapbot_lite.engine.live_plot import LivePlot, in_notebook, live_loss_plot, plot_metrics
from leapbot_lite.engine.toy import RegressionDataset, ToyRegressor


def run(out, **kw):
    torch.manual_seed(0)
    tc = TrainConfig(steps=6, batch_size=4, eval_every=3)
    return Trainer(
        ToyRegressor(4, 8, 0.0),
        RegressionDataset(16, 4, 0.0, 0),
        tc,
        out,
        eval_dataset=RegressionDataset(8, 4, 0.0, 1),
        **kw,
    ).fit(progress=False)


def test_plot_metrics_from_run_directory(tmp_path):
    result = run(tmp_path)
    fig = plot_metrics(tmp_path)
    lines = {ln.get_label(): ln for ln in fig.axes[0].get_lines()}
    assert set(lines) == {"loss", "eval/loss"}
    assert list(lines["loss"].get_ydata()) == [h["loss"] for h in result.history]
    assert list(lines["eval/loss"].get_xdata()) == [3, 6]


def test_live_plot_outside_notebook_collects_quietly(tmp_path):
    assert not in_notebook()
    with live_loss_plot() as plot:
        run(tmp_path / "a")
    assert not plot.display and plot._handle is None and plot._fig is None  # drew nothing
    assert [r["step"] for r in plot.runs["a"]] == [1, 2, 3, 4, 5, 6]
    run(tmp_path / "b")  # listener removed after the block
    assert "b" not in plot.runs


def test_live_plot_updates_one_display_in_place(tmp_path, monkeypatch):
    import IPython.display

    shown, updates = [], []

    class Handle:
        def update(self, obj):
            updates.append(obj)

    def display(obj, display_id=False):
        shown.append(obj)
        return Handle()

    monkeypatch.setattr(IPython.display, "display", display)
    plot = LivePlot(min_interval_s=0.0, display=True)
    run(tmp_path / "c", on_log=plot.update)
    assert len(shown) == 1 and len(updates) == 5  # shown once, redrawn for each later step
    assert updates[-1] is shown[0]
    assert [ln.get_label() for ln in shown[0].axes[0].get_lines()] == ["loss", "eval/loss"]
