"""``torchrun --nproc_per_node 2`` on CPU (gloo, 127.0.0.1) matches one process on the same global batch."""

import json
import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from safetensors.torch import load_file

from leapbot_lite import cli

ARGS = [
    "train",
    "toy-regression",
    "--steps",
    "12",
    "--set",
    "model.dropout=0.0",
    "--set",
    "train.ckpt_every=6",
    "--set",
    "train.grad_accum=2",
    "--set",
    "n_eval=1",  # rank 1 holds no eval item: the reduction must still agree
    "--json",
    "--no-progress",
]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def max_diff(a: Path, b: Path, name: str) -> float:
    wa, wb = load_file(str(a / name)), load_file(str(b / name))
    return max((wa[k] - wb[k]).abs().max().item() for k in wa)


@pytest.mark.skipif(
    shutil.which("torchrun") is None and not Path(sys.executable).with_name("torchrun").exists(),
    reason="torchrun not installed",
)
def test_two_processes_match_one(tmp_path, capsys):
    torchrun = shutil.which("torchrun") or str(Path(sys.executable).with_name("torchrun"))
    env = {
        **os.environ,
        "LEAPBOT_PROGRESS": "0",
        "GLOO_SOCKET_IFNAME": "lo",
        "OMP_NUM_THREADS": "1",
    }
    cmd = [
        torchrun,
        "--nnodes",
        "1",
        "--nproc_per_node",
        "2",
        "--master_addr",
        "127.0.0.1",
        "--master_port",
        str(free_port()),
        "-m",
        "leapbot_lite.cli",
        *ARGS,
        "--out",
        str(tmp_path / "ddp"),
    ]
    proc = subprocess.run(cmd, check=False, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    lines = proc.stdout.strip().splitlines()
    assert len(lines) == 1  # rank 0 alone prints the JSON line
    ddp = json.loads(lines[0])

    assert cli.main([*ARGS, "--out", str(tmp_path / "one")]) == 0
    one = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert ddp["steps"] == one["steps"] == 12
    assert abs(ddp["final_loss"] - one["final_loss"]) < 1e-5
    assert abs(ddp["eval"]["eval/loss"] - one["eval"]["eval/loss"]) < 1e-5
    assert max_diff(tmp_path / "ddp", tmp_path / "one", "model.safetensors") < 1e-5
    assert max_diff(tmp_path / "ddp", tmp_path / "one", "ema.safetensors") < 1e-5
    # rank 0 alone wrote the checkpoints (every 6 steps)
    assert sorted(p.name for p in (tmp_path / "ddp" / "checkpoints").iterdir()) == [
        "step_00000006",
        "step_00000012",
    ]
