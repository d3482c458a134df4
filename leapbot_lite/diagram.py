"""The LeapBot-WA pipeline as a box-and-arrow figure, drawn in code (notebook 00, README).

Observation -> Predictive Anchor (Stage I: frozen V-JEPA + LoRA) -> ISAE (Stage II) ->
Asymmetric MoT (Stage III: Anchor DiT and Action DiT under the mask M) -> actions, with the
static semantic cache; the paper's names and symbols (Sec. "Methodology", appendices "Detailed
Formulation of Asymmetric MoT Denoising" and "Training Paradigm"). The PNG carries no metadata,
so it is reproducible byte for byte: ``python -m leapbot_lite.diagram figures/pipeline.png``.
"""

from __future__ import annotations

import io
import sys
from pathlib import Path

from leapbot_lite.config import ConfigError, check
from leapbot_lite.io import atomic_write_bytes

WIDTH_IN, HEIGHT_IN, DPI = 12.0, 5.0, 100  # 1200 x 500 px

_STAGE_COLOURS = {"I": "#e8f0fb", "II": "#eaf6ea", "III": "#fbefe3"}
_BOX = "#ffffff"
_EDGE = "#333333"
_BLOCKED = "#c0392b"


def _box(ax, x, y, w, h, text, *, fc=_BOX, ls="-", size=9.5, weight="normal"):
    from matplotlib.patches import FancyBboxPatch

    ax.add_patch(FancyBboxPatch((x, y), w, h, boxstyle="round,pad=0.02,rounding_size=0.08",
                                fc=fc, ec=_EDGE, lw=1.2, ls=ls))
    ax.text(x + w / 2, y + h / 2, text, ha="center", va="center", fontsize=size,
            weight=weight, linespacing=1.35)


def _arrow(ax, xy_from, xy_to, *, text="", ls="-", colour=_EDGE, rad=0.0, text_xy=None,
           size=8.5):
    ax.annotate("", xy=xy_to, xytext=xy_from,
                arrowprops=dict(arrowstyle="-|>", color=colour, lw=1.4, ls=ls,
                                shrinkA=2, shrinkB=2, connectionstyle=f"arc3,rad={rad}"))
    if text:
        tx, ty = text_xy or ((xy_from[0] + xy_to[0]) / 2, (xy_from[1] + xy_to[1]) / 2 + 0.12)
        ax.text(tx, ty, text, ha="center", va="bottom", fontsize=size, color=colour)


def _stage(ax, x, w, title, key):
    from matplotlib.patches import FancyBboxPatch

    ax.add_patch(FancyBboxPatch((x, 0.25), w, 4.3, boxstyle="round,pad=0.02,rounding_size=0.15",
                                fc=_STAGE_COLOURS[key], ec="none", zorder=-1))
    ax.text(x + w / 2, 4.38, title, ha="center", va="top", fontsize=10.5, weight="bold")


def _mask_inset(ax, x, y, size):
    """The asymmetric mask M: rows = queries (s, a), columns = keys (s, a); s->a blocked."""
    from matplotlib.patches import Rectangle

    c = size / 2
    cells = {(0, 0): ("0", "#ffffff"), (0, 1): (r"$-\infty$", "#f5c6c0"),
             (1, 0): ("0", "#ffffff"), (1, 1): ("0", "#ffffff")}
    for (r, k), (label, fc) in cells.items():
        cx, cy = x + k * c, y + (1 - r) * c
        ax.add_patch(Rectangle((cx, cy), c, c, fc=fc, ec=_EDGE, lw=1.0))
        ax.text(cx + c / 2, cy + c / 2, label, ha="center", va="center", fontsize=9)
    for i, name in enumerate(("s", "a")):
        ax.text(x - 0.12, y + (1 - i) * c + c / 2, name, ha="right", va="center", fontsize=8.5)
        ax.text(x + i * c + c / 2, y + size + 0.08, name, ha="center", va="bottom", fontsize=8.5)
    ax.text(x + c, y + size + 0.3, r"asymmetric mask $\mathbf{M}$", ha="center", va="bottom",
            fontsize=8.5)
    ax.text(x + size + 0.12, y + c, "row: query\ncolumn: key", ha="left", va="center",
            fontsize=8, linespacing=1.3)


def pipeline_figure():
    """The training-and-inference pipeline of LeapBot-WA as a ``matplotlib.figure.Figure``."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(WIDTH_IN, HEIGHT_IN), dpi=DPI)
    ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
    ax.set_xlim(0, 12)
    ax.set_ylim(0, 5)
    ax.set_axis_off()
    ax.text(6.0, 4.82, "LeapBot-WA: observation to actions", ha="center", va="center",
            fontsize=12, weight="bold")

    _stage(ax, 1.6, 2.1, "Stage I: LoRA", "I")
    _stage(ax, 3.85, 1.95, "Stage II: ISAE", "II")
    _stage(ax, 5.95, 4.4, "Stage III: MoT", "III")

    # inputs
    _box(ax, 0.1, 2.55, 1.35, 1.15, "observation $\\mathbf{o}$\nthird-person +\nwrist camera",
         size=9)
    _box(ax, 0.1, 0.45, 1.35, 1.1, "instruction $l$,\nproprio $s$\n"
         r"$\mathbf{c} = \Psi_{enc}(l, s)$", size=9)
    # Stage I and II
    _box(ax, 1.72, 2.45, 1.86, 1.35, "Predictive Anchor\n$\\Phi_{\\mathrm{JEPA}}$: frozen V-JEPA\n"
         "+ LoRA residuals", size=9)
    _box(ax, 3.97, 2.45, 1.71, 1.35, "ISAE encoder\n"
         r"$\boldsymbol{\mu}, \log\boldsymbol{\sigma}^2 = \mathrm{Enc}_\phi(\mathbf{F})$"
         "\nisotropic latent $\\mathbf{z}$", size=9)
    ax.text(2.65, 2.05, "masked latent\nprediction (JEPA)", ha="center", va="center", fontsize=8,
            style="italic")
    ax.text(4.82, 2.05, r"$\mathcal{L}_{\mathrm{rec}} + \beta\mathcal{L}_{\mathrm{KL}}$"
            "\n" r"$+ \lambda_{\mathrm{iso}}\mathcal{L}_{\mathrm{iso}}$ (SIGReg)",
            ha="center", va="center", fontsize=8)
    _arrow(ax, (1.45, 3.12), (1.72, 3.12))
    _arrow(ax, (3.58, 3.12), (3.97, 3.12), text=r"$\mathbf{F}^{(v)}$", text_xy=(3.77, 3.2))
    # Stage III: the two DiTs, the mask, the inference-time cache
    _box(ax, 6.1, 2.85, 1.75, 1.05, "Anchor DiT\nnoisy semantic $\\mathbf{z}^t$\n"
         "(training only)", size=9)
    _box(ax, 6.1, 0.7, 1.75, 1.05, "Action DiT\nnoisy actions $\\mathbf{a}^t$", size=9)
    _arrow(ax, (5.68, 3.3), (6.1, 3.3), text=r"$\mathbf{z}$", text_xy=(5.89, 3.38))
    _arrow(ax, (6.65, 2.85), (6.65, 1.75), text="K, V", text_xy=(6.42, 2.2))
    _arrow(ax, (7.2, 1.75), (7.2, 2.85), colour=_BLOCKED, ls="--")
    ax.text(7.28, 2.3, "blocked", ha="left", va="center", fontsize=8, color=_BLOCKED)
    _arrow(ax, (1.45, 1.0), (6.1, 1.0), text=r"context $\mathbf{c}$ (cross-attention, both DiTs)",
           text_xy=(3.77, 1.07))
    _box(ax, 8.1, 2.75, 2.1, 1.25, "static semantic cache\n(inference only)\n"
         r"$\mathbf{H}_{s,\mathrm{cache}} = f_{\mathrm{sem}}(\mathbf{o}_0, \mathbf{c})$"
         "\nreplaces the Anchor DiT", ls="--", size=8.5)
    _arrow(ax, (8.5, 2.75), (7.85, 1.65), ls="--")
    _mask_inset(ax, 8.6, 1.2, 0.9)
    # output
    _box(ax, 10.5, 0.5, 1.4, 1.15, "actions\n"
         r"$\hat{\mathbf{a}}_{t:t+H-1}$" "\n(first $R$ executed)", size=9)
    _arrow(ax, (7.85, 0.85), (10.5, 0.85))
    return fig


def png_bytes() -> bytes:
    """:func:`pipeline_figure` as PNG bytes (no metadata), e.g. for ``IPython.display.Image``."""
    buf = io.BytesIO()
    pipeline_figure().savefig(buf, format="png", dpi=DPI, metadata={"Software": None})
    return buf.getvalue()


def save(path: str | Path) -> Path:
    """Write :func:`png_bytes` to ``path`` (atomic); returns the path."""
    path = Path(path)
    check(path.suffix.lower() == ".png", "path", "a file name ending in .png", str(path))
    atomic_write_bytes(path, png_bytes())
    return path


def main(argv: list[str] | None = None) -> int:
    """``python -m leapbot_lite.diagram OUT.png``: exit 2 with one stderr line on a bad path."""
    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) != 1 or args[0] in ("-h", "--help"):
        print("usage: python -m leapbot_lite.diagram OUT.png", file=sys.stderr)
        return 0 if args[:1] in (["-h"], ["--help"]) else 2
    try:
        print(save(args[0]))
    except (ConfigError, OSError) as e:
        print(f"leapbot_lite.diagram: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
