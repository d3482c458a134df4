"""``leapbot train``: SIGKILL + --resume equals an uninterrupted run; kills inside a save."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from safetensors.torch import load_file

from leapbot_lite import cli
from leapbot_lite.config import ConfigError
from leapbot_lite.engine.checkpoint import list_checkpoints

# Runs `leapbot train ...` in a subprocess with a test-only patch applied first:
#   slow          - 50 ms per loss call, so the test can SIGKILL the run from outside
#   kill-in-save  - the process SIGKILLs itself after writing half of the step-20 state.pt
WRAPPER = r"""
import os, signal, sys, time
from pathlib import Path
import torch
from leapbot_lite import cli
from leapbot_lite.config import ConfigError
from leapbot_lite.engine import toy
mode = sys.argv[1]
if mode == "slow":
    real_loss = toy.ToyRegressor.loss
    def loss(self, batch):
        time.sleep(0.05)
        return real_loss(self, batch)
    toy.ToyRegressor.loss = loss
elif mode == "kill-in-save":
    real_save = torch.save
    def save(obj, f, *a, **k):
        real_save(obj, f, *a, **k)
        if isinstance(obj, dict) and obj.get("step") == 20:
            data = Path(f).read_bytes()
            Path(f).write_bytes(data[: len(data) // 2])
            os.kill(os.getpid(), signal.SIGKILL)
    torch.save = save
sys.exit(cli.main(sys.argv[2:]))
"""

ARGS = ["train", "toy-regression", "--steps", "40", "--json", "--no-progress"]


def run_inprocess(capsys, *args) -> dict:
    assert cli.main([*ARGS, *args]) == 0
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def start(tmp_path, mode, out) -> subprocess.Popen:
    script = tmp_path / "wrapper.py"
    script.write_text(WRAPPER)
    env = {**os.environ, "LEAPBOT_PROGRESS": "0"}
    return subprocess.Popen(
        [sys.executable, str(script), mode, *ARGS, "--out", str(out)],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )


def weights_diff(a: Path, b: Path) -> float:
    wa, wb = load_file(str(a / "model.safetensors")), load_file(str(b / "model.safetensors"))
    assert wa.keys() == wb.keys()
    return max((wa[k] - wb[k]).abs().max().item() for k in wa)


def test_sigkill_after_first_checkpoint_then_resume(tmp_path, capsys):
    out = tmp_path / "killed"
    proc = start(tmp_path, "slow", out)
    first = out / "checkpoints" / "step_00000010"
    deadline = time.monotonic() + 240
    while not first.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    _, err = proc.communicate()
    assert proc.returncode == -signal.SIGKILL, err.decode()[-2000:]
    assert (
        first.exists()
        and not (out / "done.json").exists()
        and not (out / "model.safetensors").exists()
    )

    ref = run_inprocess(capsys, "--out", str(tmp_path / "ref"))
    resumed = run_inprocess(capsys, "--out", str(out), "--resume")
    assert resumed["steps"] == ref["steps"] == 40
    assert abs(resumed["final_loss"] - ref["final_loss"]) < 1e-6
    assert weights_diff(out, tmp_path / "ref") < 1e-6
    steps = [json.loads(x)["step"] for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert steps == list(range(1, 41))
    assert (
        json.loads((out / "done.json").read_text())["summary"]["final_loss"]
        == resumed["final_loss"]
    )


def test_kill_during_checkpoint_save_leaves_no_half_checkpoint(tmp_path, capsys):
    out = tmp_path / "run"
    proc = start(tmp_path, "kill-in-save", out)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == -signal.SIGKILL, err.decode()[-2000:]
    root = out / "checkpoints"
    temps = list(root.glob(".step_00000020.*.tmp"))
    assert len(temps) == 1 and (temps[0] / "state.pt").exists()  # the torn save is there...
    assert [p.name for p in list_checkpoints(root)] == ["step_00000010"]  # ...but never listed

    resumed = run_inprocess(capsys, "--out", str(out), "--resume")
    ref = run_inprocess(capsys, "--out", str(tmp_path / "ref"))
    assert abs(resumed["final_loss"] - ref["final_loss"]) < 1e-6
    assert weights_diff(out, tmp_path / "ref") < 1e-6
    assert not list(root.glob(".*.tmp"))  # cleaned on resume


def test_set_overrides_and_errors(tmp_path, capsys):
    def settings(lr):
        return ["--out", str(tmp_path / "a"), "--steps", "3", "--set", "model.hidden=4",
                "--set", f"train.lr={lr}", "--seed", "3"]

    res = run_inprocess(capsys, *settings("1e-2"))
    c = json.loads((tmp_path / "a" / "done.json").read_text())["config"]
    assert (c["model"]["hidden"], c["train"]["lr"], c["train"]["seed"]) == (4, 0.01, 3)
    assert res["steps"] == 3 and set(res["losses"]) >= {"loss", "mse"}
    assert (
        cli.main([*ARGS, "--out", str(tmp_path / "a"), "--steps", "3", "--set", "model.hidden=4.5"])
        == 2
    )
    assert "toy-regression.model.hidden: expected an int, got '4.5'" in capsys.readouterr().err
    assert cli.main([*ARGS, "--out", str(tmp_path / "a"), "--set", "model.hiden=4"]) == 2
    err = capsys.readouterr().err
    assert "toy-regression.model.hiden: expected a field of ToyModelConfig" in err
    assert "'hidden'" in err  # the valid names are listed
    assert cli.main([*ARGS, "--out", str(tmp_path / "a"), "--set", "lr=1e-2"]) == 2
    assert "toy-regression.lr: expected a field of ToyRegressionConfig" in capsys.readouterr().err
    assert cli.main([*ARGS, "--out", str(tmp_path / "a"), "--set", "isae.lambda_iso=0"]) == 2
    assert "isae.lambda_iso" in capsys.readouterr().err  # not a prerequisite of toy-regression
    # resuming with a different config says which field differs
    assert cli.main([*ARGS, *settings("2e-2"), "--resume"]) == 2
    assert "toy-regression.train.lr: 0.01 != 0.02" in capsys.readouterr().err


def test_overrides_route_to_prerequisite_stages():
    import argparse

    from leapbot_lite.engine import cli_train
    from leapbot_lite.engine.pipeline import resolve

    parser = argparse.ArgumentParser()
    cli_train.add_arguments(parser)
    args = parser.parse_args(
        ["policy", "--set", "isae.model.lambda_iso=0", "--set", "lambda_s=0.5",
         "--set", "mot.mask_variant=parity", "--set", "use_semantic=false",
         "--set", "train.lr=3e-4", "--set", "isae.train.seed=2", "--seed", "5"]
    )
    overrides = cli_train.build_overrides(args)
    assert overrides == {
        "isae": {"model.lambda_iso": "0", "train.seed": "2"},
        "policy": {"lambda_s": "0.5", "mot.mask_variant": "parity", "use_semantic": "false",
                   "train.lr": "3e-4", "train.seed": 5},
    }
    configs = resolve("policy", "toy", overrides)  # text coerced to the fields' types
    p, i = configs["policy"], configs["isae"]
    assert (p.lambda_s, p.mot.mask_variant, p.use_semantic, p.train.lr, p.train.seed) == \
        (0.5, "parity", False, 3e-4, 5)
    assert (i.model.lambda_iso, i.train.seed) == (0.0, 2)
    args = parser.parse_args(["policy", "--set", "isae.model.lambda_iso=0", "--set",
                              "isae.model.lambda_iso=0.25"])
    with pytest.raises(ConfigError, match=r"--set isae\.model\.lambda_iso.*given once"):
        cli_train.build_overrides(args)
    args = parser.parse_args(["policy", "--set", "isae.lambda_iso=0"])
    with pytest.raises(ConfigError, match=r"isae\.lambda_iso: expected a field of ISAEStageConfig"):
        resolve("policy", "toy", cli_train.build_overrides(args))


def test_second_train_into_the_same_directory_is_refused(tmp_path, capsys):
    from leapbot_lite.engine.pipeline import stage_lock

    out = tmp_path / "busy"
    with stage_lock(out):  # stands in for a running `leapbot train --out busy`
        assert cli.main([*ARGS, "--out", str(out), "--steps", "2"]) == 2
        assert "another process is building it" in capsys.readouterr().err
    assert cli.main([*ARGS, "--out", str(out), "--steps", "2"]) == 0  # free again


def test_non_training_stage_ends_without_a_loss(tmp_path, capsys):
    # `leapbot train demos|suite|latents` builds the artifact; its summary has no steps/loss,
    # and that is not an error (it used to be one, after the work was done)
    from leapbot_lite.engine.pipeline import STAGES

    assert [s for s, spec in STAGES.items() if not spec.trains] == ["demos", "suite", "latents"]
    out = tmp_path / "demos"
    argv = ["train", "demos", "--scale", "toy", "--out", str(out), "--set", "episodes=1",
            "--json", "--no-progress"]
    assert cli.main(argv) == 0
    record = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert record["stage"] == "demos" and (out / "done.json").exists()
    assert "final_loss" not in record
