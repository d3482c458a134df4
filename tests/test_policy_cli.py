"""``leapbot train policy --scale toy`` through the engine's CLI: trains, checkpoints, resumes
(``--resume``), and its JSON line reports every loss term, each lower than at step 0.

The latents stage is pre-built (fake encoders) at the exact cache key the pipeline computes,
so the CLI resolves its prerequisite without training JEPA/ISAE; everything downstream is real.
"""

import json
import os
import shutil
import subprocess
import sys

import pytest
import torch
from safetensors.torch import load_file

from leapbot_lite.config import config_to_dict
from leapbot_lite.engine.pipeline import stage_config, stage_key
from leapbot_lite.policy.latents import build_latent_dataset
from leapbot_lite.policy.stages import make_text_encoder
from test_policy_latents import FakeFX, FakeISAE, make_demos, make_sources


@pytest.fixture()
def artifacts(tmp_path, monkeypatch):
    root = tmp_path / "artifacts"
    monkeypatch.setenv("LEAPBOT_ARTIFACTS", str(root))
    cfg = stage_config("latents", "toy")
    lat = root / "toy" / stage_key("latents", "toy")
    demos = make_demos(tmp_path, n=6)
    enc, isae = make_sources(tmp_path)
    text, rec = make_text_encoder(cfg)
    summary = build_latent_dataset(demos, enc, isae, lat, cfg, text, show_progress=False,
                                   fx=FakeFX(), isae=FakeISAE(), text_record=rec)
    (lat / "done.json").write_text(json.dumps({"stage": "latents", "scale": "toy",
                                               "config": config_to_dict(cfg), "summary": summary}))
    return root


def leapbot(root, *args):
    env = {**os.environ, "LEAPBOT_ARTIFACTS": str(root), "LEAPBOT_SCALE": "toy",
           "LEAPBOT_PROGRESS": "0", "OMP_NUM_THREADS": "1"}
    p = subprocess.run([sys.executable, "-m", "leapbot_lite.cli", "train", "policy", *args],
                       capture_output=True, text=True, env=env, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    lines = p.stdout.strip().splitlines()
    return json.loads(lines[-1])


@pytest.mark.slow  # three CLI runs in subprocesses (the in-process equivalent: test_policy_stage)
def test_cli_trains_checkpoints_resumes_and_reports_every_loss(artifacts, tmp_path):
    out = tmp_path / "run"
    common = ["--scale", "toy", "--out", str(out), "--steps", "24", "--set", "train.ckpt_every=8",
              "--set", "heldout_episodes=2", "--set", "train.batch_size=16",
              "--set", "euler_steps=3",
              "--set", "lambda_obj=0", "--json"]  # synthetic demos: no UR5 objects to target
    s = leapbot(artifacts, *common)
    assert s["stage"] == "policy" and s["steps"] == 24
    assert set(s["losses"]) == {"action", "semantic", "future", "total"}
    for k, v in s["losses"].items():
        assert v < s["initial_losses"][k], (k, v, s["initial_losses"][k])
    assert len(list((out / "checkpoints").iterdir())) >= 1
    final = load_file(str(out / "model.safetensors"))
    # interrupt after the step-16 checkpoint, then `--resume`: same final weights
    (out / "model.safetensors").unlink()
    shutil.rmtree(sorted((out / "checkpoints").iterdir())[-1])
    r = leapbot(artifacts, *common, "--resume")
    again = load_file(str(out / "model.safetensors"))
    assert r["steps"] == 24 and all(torch.equal(final[k], again[k]) for k in final)
    assert r["losses"] == s["losses"]


def test_cli_ablation_overrides_reach_the_policy_config(artifacts, tmp_path):
    s = leapbot(artifacts, "--scale", "toy", "--out", str(tmp_path / "ns"), "--steps", "2",
                "--set", "use_semantic=false", "--set", "mot.mask_variant=parity", "--set",
                "lambda_f=0.5", "--set",
                "heldout_episodes=2", "--set", "euler_steps=2", "--set", "lambda_obj=0", "--json")
    assert s["variant"] == "no-semantic" and set(s["losses"]) == {"action", "total"}
    rec = json.loads((tmp_path / "ns" / "policy.json").read_text())["policy"]
    assert (rec["use_semantic"], rec["mot"]["mask_variant"], rec["lambda_f"]) == (False, "parity",
                                                                                  0.5)
