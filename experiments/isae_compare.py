"""Does SIGReg make the ISAE latents isotropic (paper Table 4, ``tab:main_ablation``)?

Builds (or reuses) the ``isae`` stage with and without SIGReg (``model.lambda_iso=0``), or takes
two existing runs (``--sig-dir`` / ``--kl-dir``), and writes the three-way comparison of
:mod:`leapbot_lite.isae.compare` as ``<out>.md`` and ``<out>.json`` (``--png``: the figure)::

    python -m experiments.isae_compare --scale small --out figures/isae_isotropy_small
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

import torch

from leapbot_lite.io import atomic_write_bytes, atomic_write_json
from leapbot_lite.isae.compare import compare_artifacts, latent_sets, load_pair, markdown


def write_table(
    result: dict, out: str | Path, command: str, title: str, notes: str = ""
) -> tuple[Path, Path]:
    """Write ``<out>.md`` and ``<out>.json`` (the JSON holds the rows, verdict and full reports)."""
    out = Path(out)
    md, js = out.with_suffix(".md"), out.with_suffix(".json")
    atomic_write_bytes(md, markdown(result, command, title, notes).encode())
    atomic_write_json(js, {"command": command, **result})
    return md, js


def save_figure(result: dict, sig_dir, kl_dir, path: Path) -> Path:
    """Spectra of the three latent sets and their projection on one direction, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from leapbot_lite.io import atomic_path
    from leapbot_lite.isae import plots

    tokens, kl, sig = load_pair(sig_dir, kl_dir)
    sets = latent_sets(tokens, kl, sig)
    fig, axes = plt.subplots(1, 4, figsize=(18, 3.8))
    plots.plot_spectra({k: result["reports"][k] for k in sets}, ax=axes[0])
    plots.plot_projection_hist(sets, direction=0, axes=axes[1:])
    for ax in axes[1:]:
        ax.title.set_fontsize(8)
    axes[0].legend(fontsize=6)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close("all")
    return path


def main(argv=None) -> int:
    """Build (or reuse) both ISAEs and write the table; ``--sig-dir/--kl-dir`` use existing runs."""
    import logging

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--scale", default=None)
    p.add_argument("--out", required=True, help="output path without suffix (writes .md and .json)")
    p.add_argument(
        "--set", action="append", default=[], help="isae override field=value (both runs)"
    )
    p.add_argument("--sig-dir", default=None, help="an existing isae artifact trained with SIGReg")
    p.add_argument(
        "--kl-dir", default=None, help="an existing isae artifact trained with lambda_iso=0"
    )
    p.add_argument("--threads", type=int, default=None, help="torch intra-op threads")
    p.add_argument("--notes", default="", help="text appended to the markdown")
    p.add_argument(
        "--png", action="store_true", help="also write <out>.png (spectra + projections)"
    )
    a = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, stream=sys.stderr)
    if a.threads:
        torch.set_num_threads(a.threads)
    if a.sig_dir and a.kl_dir:
        sig, kl = Path(a.sig_dir), Path(a.kl_dir)
    else:
        from leapbot_lite.engine.pipeline import ensure

        over = dict(s.split("=", 1) for s in a.set)
        sig = ensure("isae", a.scale, overrides={"isae": over})
        kl = ensure("isae", a.scale, overrides={"isae": {**over, "model.lambda_iso": 0.0}})
    result = compare_artifacts(sig, kl)
    args = list(argv if argv is not None else sys.argv[1:])
    if "--notes" in args:  # the notes are printed under the table, not in the command line
        i = args.index("--notes")
        args = args[:i] + args[i + 2 :]
    command = "python -m experiments.isae_compare " + shlex.join(args)
    md, js = write_table(
        result, a.out, command, f"ISAE isotropy, scale={a.scale or 'env'}", a.notes
    )
    files = {"md": str(md), "json": str(js)}
    if a.png:
        files["png"] = str(save_figure(result, sig, kl, Path(a.out).with_suffix(".png")))
    print(json.dumps({**files, "verdict": result["verdict"]}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
