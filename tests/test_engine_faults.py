"""Fault injection: ``leapbot train policy --scale toy`` SIGKILLed five times at random moments
mid-training and resumed after each ends with the same final loss and byte-identical weight
files as an uninterrupted run.

The prerequisites (demos -> ... -> latents, ~30 s on one core) are built once for the module
into its own artifact directory; every training run is a subprocess of the real CLI.
"""

import hashlib
import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from leapbot_lite.engine.checkpoint import latest_checkpoint

STEPS = 120  # ~60 ms each on one core: every kill below lands mid-training
TRAIN = ["train", "policy", "--scale", "toy", "--steps", str(STEPS), "--set",
         "train.ckpt_every=5",
         "--json", "--no-progress"]


@pytest.fixture(scope="module")
def artifacts(tmp_path_factory):
    from leapbot_lite.engine.pipeline import ensure

    root = tmp_path_factory.mktemp("faults") / "artifacts"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("LEAPBOT_ARTIFACTS", str(root))
        ensure("latents", "toy", progress=False)
    return root


def start(root: Path, out: Path, *extra: str) -> subprocess.Popen:
    env = {**os.environ, "LEAPBOT_ARTIFACTS": str(root), "LEAPBOT_SCALE": "toy",
           "LEAPBOT_PROGRESS": "0", "OMP_NUM_THREADS": "1"}
    return subprocess.Popen([sys.executable, "-m", "leapbot_lite.cli", *TRAIN, "--out", str(out),
                             *extra], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def finish(proc: subprocess.Popen) -> dict:
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err.decode()[-3000:]
    return json.loads(out.decode().strip().splitlines()[-1])


def step_of(ckpt: Path | None) -> int:
    return int(ckpt.name.split("_")[1]) if ckpt is not None else 0


def weight_digests(out: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(out.glob("*.safetensors"))}


@pytest.mark.slow  # ~1.5 min on one core, most of it process start-up and the prerequisites
def test_five_random_sigkills_then_resume_equal_an_uninterrupted_run(artifacts, tmp_path):
    rng = random.Random(1234)
    out = tmp_path / "killed"
    kills = []
    for i in range(5):
        proc = start(artifacts, out, *(["--resume"] if i else []))
        before = step_of(latest_checkpoint(out / "checkpoints"))
        deadline = time.monotonic() + 120
        # wait until this run has trained past its starting checkpoint, then a random delay
        while step_of(latest_checkpoint(out / "checkpoints")) <= before:
            assert proc.poll() is None, proc.communicate()[1].decode()[-3000:]
            assert time.monotonic() < deadline
            time.sleep(0.01)
        time.sleep(rng.uniform(0.0, 0.6))
        assert proc.poll() is None, "the run finished before the kill"
        proc.send_signal(signal.SIGKILL)
        _, err = proc.communicate()
        assert proc.returncode == -signal.SIGKILL, err.decode()[-3000:]
        assert not (out / "done.json").exists()
        kills.append(step_of(latest_checkpoint(out / "checkpoints")))
    assert 0 < kills[0] and kills[-1] < STEPS and kills == sorted(kills)
    resumed = finish(start(artifacts, out, "--resume"))
    ref_out = tmp_path / "ref"
    ref = finish(start(artifacts, ref_out))

    assert resumed["steps"] == ref["steps"] == STEPS
    assert resumed["final_loss"] == ref["final_loss"]
    assert resumed["losses"] == ref["losses"]
    digests = weight_digests(out)
    assert "model.safetensors" in digests and digests == weight_digests(ref_out)
    assert json.loads((out / "done.json").read_text())["sha256"] == digests
    logged = [[json.loads(x)["step"] for x in (o / "metrics.jsonl").read_text().splitlines()]
              for o in (out, ref_out)]
    assert logged[0] == logged[1]
    assert not list(tmp_path.glob(".*.lock"))
