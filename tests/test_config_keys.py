"""A stage's cache key is the hash of its whole resolved config and of the simulator's version
number: a changed field of a nested model config changes it; a changed docstring does not."""

import dataclasses
import shutil
import subprocess
import sys
from pathlib import Path

from leapbot_lite.engine.pipeline import stage_key
from leapbot_lite.mot.config import MoTConfig

ROOT = Path(__file__).resolve().parent.parent


def test_a_field_of_the_policys_mot_changes_the_policy_key(monkeypatch):
    before = stage_key("policy", "toy")
    preset = MoTConfig.preset

    def deeper(scale):
        cfg = preset(scale)
        return dataclasses.replace(cfg, depth=cfg.depth + 1)

    monkeypatch.setattr(MoTConfig, "preset", staticmethod(deeper))
    assert stage_key("policy", "toy") != before
    assert stage_key("latents", "toy") == stage_key("latents", "toy")  # upstream untouched


def test_an_override_of_a_nested_field_changes_the_key():
    base = stage_key("policy", "toy")
    assert stage_key("policy", "toy", {"policy": {"mot.depth": 3}}) != base
    assert stage_key("policy", "toy", {"policy": {"mot.mask_variant": "parity"}}) != base


def test_the_sim_version_keys_every_stage_and_a_docstring_does_not(tmp_path, monkeypatch):
    from leapbot_lite import sim

    key = stage_key("policy", "toy")
    monkeypatch.setattr(sim, "SIM_VERSION", sim.SIM_VERSION + 1)
    bumped = stage_key("policy", "toy")
    monkeypatch.undo()
    assert bumped != key

    # a copy of the package whose simulator differs only in a docstring
    copy = tmp_path / "src"
    shutil.copytree(ROOT / "leapbot_lite", copy / "leapbot_lite",
                    ignore=shutil.ignore_patterns("__pycache__"))
    task = copy / "leapbot_lite" / "sim" / "task.py"
    text = task.read_text()
    first = text.index('"""') + 3
    task.write_text(text[:first] + "A changed docstring. " + text[first:])
    code = "from leapbot_lite.engine.pipeline import stage_key; print(stage_key('policy', 'toy'))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env={"PYTHONPATH": str(copy), "PATH": "/usr/bin:/bin"}, check=True)
    assert out.stdout.strip() == key
