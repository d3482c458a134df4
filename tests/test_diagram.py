"""The pipeline diagram: it draws, names the paper's stages and is byte-for-byte reproducible."""

import subprocess
import sys

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import pytest  # noqa: E402

from leapbot_lite import diagram  # noqa: E402

EXPECTED = (
    "observation",
    "Predictive Anchor",
    "ISAE",
    "Anchor DiT",
    "Action DiT",
    "asymmetric mask",
    "static semantic cache",
    "actions",
    "Stage I",
    "LoRA",
    "Stage II",
    "Stage III",
    "MoT",
)


def _texts(fig) -> str:
    return "\n".join(t.get_text() for t in fig.findobj(matplotlib.text.Text))


def test_pipeline_figure_draws_the_paper_stages():
    fig = diagram.pipeline_figure()
    try:
        assert isinstance(fig, matplotlib.figure.Figure)
        text = _texts(fig)
        for label in EXPECTED:
            assert label in text, label
        fig.canvas.draw()  # mathtext in every label must parse
    finally:
        plt.close(fig)


def test_save_is_deterministic_and_about_1200_px(tmp_path):
    a, b = tmp_path / "a.png", tmp_path / "b.png"
    diagram.save(a)
    diagram.save(b)
    assert a.read_bytes() == b.read_bytes()
    data = a.read_bytes()
    width = int.from_bytes(data[16:20], "big")  # PNG IHDR width
    assert 1100 <= width <= 1300
    assert len(data) < 200_000


def test_cli_writes_the_png_and_refuses_a_missing_argument(tmp_path):
    out = tmp_path / "pipeline.png"
    ok = subprocess.run([sys.executable, "-m", "leapbot_lite.diagram", str(out)],
                        capture_output=True, text=True)
    assert ok.returncode == 0, ok.stderr
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    bad = subprocess.run([sys.executable, "-m", "leapbot_lite.diagram", str(tmp_path / "x.jpg")],
                         capture_output=True, text=True)
    assert bad.returncode == 2
    assert len(bad.stderr.strip().splitlines()) == 1 and "Traceback" not in bad.stderr
    assert not (tmp_path / "x.jpg").exists()


def test_png_bytes_match_the_saved_file(tmp_path):
    assert diagram.save(tmp_path / "p.png").read_bytes() == diagram.png_bytes()


@pytest.mark.parametrize("name", ["pipeline_figure", "png_bytes", "save", "main"])
def test_public_names(name):
    assert callable(getattr(diagram, name))
