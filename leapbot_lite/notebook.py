"""Notebook helpers: ``scale = setup()``; the ``study_*`` functions give notebooks 04 and 05
the policy they study, by one switch (``$LEAPBOT_PRETRAINED``): the shipped
``pretrained/small`` weights, or the stages trained at the scale.
"""

from __future__ import annotations

import os
from pathlib import Path

from leapbot_lite.config import artifacts_root, check, get_scale, repo_root, seed_everything


def setup(seed: int = 0, scale: str | None = None) -> str:
    """Seed, pick the scale (``$LEAPBOT_SCALE``, default ``toy``), print and return it."""
    scale = get_scale(scale)
    seed_everything(seed)
    print(f"leapbot-lite: scale={scale!r} (set LEAPBOT_SCALE=toy|small|paper), seed={seed}, "
          f"artifacts in {shown(artifacts_root())}")
    return scale


def shown(path) -> str:
    """``path`` as a notebook prints it: relative to the repository when inside it."""
    path, root = Path(path).resolve(), repo_root().resolve()
    return str(path.relative_to(root)) if path.is_relative_to(root) else str(path)


def show_source(obj, start: str | None = None, lines: int | None = None):
    """The source of a function, class or method (``inspect.getsource``) as Markdown (text
    without IPython). ``start``: from the first line that contains this text (``"def loss"``);
    ``lines``: at most this many lines."""
    import inspect
    import textwrap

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


# ------------------------------------------------------------------ shipped or trained weights
PRETRAINED_ENV = "LEAPBOT_PRETRAINED"  # the notebooks' switch: "small" = pretrained/small


def pretrained_switch() -> str:
    """The weights a notebook studies: ``$LEAPBOT_PRETRAINED`` (``"small"``: the shipped
    ``pretrained/small``), or ``""``: train (or reuse the cached) stages at the scale."""
    name = os.environ.get(PRETRAINED_ENV, "").strip()
    if name:
        from leapbot_lite.pretrained import bundle_dir, verify_bundle

        verify_bundle(bundle_dir(name))
        print(f"weights: pretrained/{name}, checksums verified (${PRETRAINED_ENV}; unset it to "
              f"train at the scale instead)")
    else:
        print(f"weights: trained at this scale (set ${PRETRAINED_ENV}=small for the shipped ones)")
    return name


def study_policy(scale: str, pretrained: str = ""):
    """The policy directory a notebook studies: the verified bundle ``pretrained/NAME``'s, else
    the policy stage at ``scale`` (built on first use)."""
    if pretrained:
        from leapbot_lite.pretrained import bundle_dir, policy_of

        return policy_of(bundle_dir(pretrained))
    from leapbot_lite.engine.pipeline import ensure

    return ensure("policy", scale)


def study_heldout(model, policy_dir, pretrained: str = "", episodes: int = 10):
    """Held-out windows of the studied policy: its held-out demonstrations, or for shipped
    weights ``episodes`` new expert episodes on held-out scenes, encoded by the bundle
    (``analysis.fresh_heldout``, cached under the artifact root)."""
    from leapbot_lite.policy import analysis

    if not pretrained:
        return analysis.heldout_dataset(model)
    out = artifacts_root() / "pretrained" / pretrained / f"heldout-{episodes}"
    return analysis.heldout_dataset(model, analysis.fresh_heldout(policy_dir, out, episodes))


def study_decoder(scale: str, pretrained: str = ""):
    """The latent decoder probe of the studied policy's latents: the bundle's, else the
    ``decoder`` stage at ``scale``."""
    from leapbot_lite.policy.decoder import load_decoder

    if pretrained:
        from leapbot_lite.pretrained import bundle_dir, decoder_of

        path = decoder_of(bundle_dir(pretrained))
        check(path is not None, f"pretrained/{pretrained}",
              "a bundle with a latent decoder (export-pretrained --decoder DIR)", "none shipped")
        return load_decoder(path)
    from leapbot_lite.engine.pipeline import ensure

    return load_decoder(ensure("decoder", scale))


def study_closed_loop(scale: str, pretrained: str = "") -> dict:
    """Notebook 05's evaluation: ``{"full": the full model on held-out seeds, "tables": the
    directory of the result tables, "rollouts": its saved rollouts}``. Trained weights:
    ``reproduce`` at ``scale`` (few episodes at toy); shipped weights: the bundle's policy on 20
    held-out seeds, beside the committed tables of ``figures/reproduce_NAME``."""
    from leapbot_lite.evaluation.reproduce import ReproduceConfig, reproduce

    if pretrained:
        from leapbot_lite.evaluation.evaluate import evaluate, policy_world
        from leapbot_lite.evaluation.workers import AgentFactory

        pol = study_policy(scale, pretrained)
        out = artifacts_root() / "pretrained" / pretrained / "notebook05"
        full = evaluate(AgentFactory(str(pol)), policy_world(pol), episodes=20, seed=0,
                        save_dir=out / "rollouts" / "full", progress_bar=False)
        return {"full": full, "tables": repo_root() / "figures" / f"reproduce_{pretrained}",
                "rollouts": out / "rollouts" / "full"}
    cfg = ReproduceConfig.preset(scale)
    if scale == "toy":
        cfg = ReproduceConfig(episodes=3, perturb_episodes=1, ablation_episodes=1,
                              bench_seconds=0.5)
    out = artifacts_root() / scale / "notebook05"
    results = reproduce(scale, out, cfg=cfg)
    return {"full": results["evaluations"]["full/clean"], "tables": out,
            "rollouts": out / "rollouts" / "full"}


def live(draw, **controls):
    """An explorable figure: ``draw(**values)`` is drawn at once as an ordinary cell output
    (unlike ``ipywidgets.interact``, it shows on a rendered page), then the controls (ipywidgets
    by keyword) are shown above an output area that every change redraws; returns that area."""
    import ipywidgets as widgets
    import matplotlib.pyplot as plt
    from IPython.display import display

    check(bool(controls) and all(isinstance(c, widgets.ValueWidget) for c in controls.values()),
          "live controls", "one or more ipywidgets value widgets, by keyword",
          {k: type(c).__name__ for k, c in controls.items()})

    def values():
        return {k: c.value for k, c in controls.items()}

    draw(**values())
    plt.show()
    out = widgets.Output()

    def redraw(_change=None):
        with out:
            out.clear_output(wait=True)
            draw(**values())
            plt.show()

    for name, control in controls.items():
        control.description = control.description or name
        control.observe(redraw, "value")
    display(widgets.HBox(list(controls.values())), out)
    return out
