"""Refused commands change nothing; weights carry checksums and are byte-reproducible; locks.

A ``leapbot train`` into a directory first checks what the directory holds (stage, config) and
refuses with one line naming it, every byte left as it was; ``--force`` replaces another
stage's directory without leaving its files behind. ``done.json`` records the SHA-256 of every
final ``*.safetensors`` and loading checks it. Lock files are removed on exit.
"""

import hashlib
import json
import threading
import time
from pathlib import Path

import pytest

from leapbot_lite import cli
from leapbot_lite.config import ConfigError
from leapbot_lite.engine import pipeline
from leapbot_lite.engine.checkpoint import CheckpointError, load_model_weights
from leapbot_lite.engine.pipeline import ensure, stage_key, stage_lock
from leapbot_lite.engine.toy import ToyRegressor

ARGS = ["train", "toy-regression", "--steps", "4", "--json", "--no-progress"]


def tree(root: Path) -> dict[str, str]:
    """Relative path -> sha256 of every file under ``root`` (hidden ones included)."""
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def train(capsys, out, *args) -> tuple[int, str]:
    rc = cli.main([*ARGS, "--out", str(out), *args])
    return rc, capsys.readouterr().err


@pytest.fixture(autouse=True)
def _artifacts(tmp_path, monkeypatch):
    monkeypatch.setenv("LEAPBOT_ARTIFACTS", str(tmp_path / "artifacts"))


def test_refused_resume_into_a_finished_directory_changes_no_byte(tmp_path, capsys):
    out = tmp_path / "run"
    assert train(capsys, out)[0] == 0
    before = tree(out)
    assert {"done.json", "config.json", "model.safetensors"} <= set(before)
    for extra in (["--set", "train.lr=1e-2", "--resume"], ["--set", "train.lr=1e-2"],
                  ["--steps", "5"]):
        rc, err = train(capsys, out, *extra)
        assert rc == 2, (extra, err)
        last = err.strip().splitlines()[-1]
        assert str(out) in last and "toy-regression" in last, last
        assert tree(out) == before, extra
    assert "toy-regression.train.lr: 0.003 != 0.01" in train(capsys, out, "--set",
                                                             "train.lr=1e-2")[1]
    assert train(capsys, out, "--resume")[0] == 0  # the same settings resume


def test_refused_trainer_resume_leaves_config_json(tmp_path):
    import torch

    from leapbot_lite.engine import TrainConfig, Trainer
    from leapbot_lite.engine.toy import RegressionDataset

    def fit(lr):
        torch.manual_seed(0)
        model = ToyRegressor(4, 8, 0.0)
        tc = TrainConfig(steps=3, batch_size=4, lr=lr, ckpt_every=1)
        return Trainer(model, RegressionDataset(16, 4, 0.0, 0), tc, tmp_path / "t").fit(
            resume=True, progress=False
        )

    fit(1e-2)
    before = tree(tmp_path / "t")
    with pytest.raises(ConfigError, match="lr"):
        fit(2e-2)
    assert tree(tmp_path / "t") == before


def test_train_into_another_stages_directory_needs_force(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(pipeline.STAGES, "toy-two", pipeline.STAGES["toy-regression"])
    out = tmp_path / "other"
    assert cli.main(["train", "toy-two", "--steps", "3", "--out", str(out), "--no-progress"]) == 0
    (out / "encoder.safetensors").write_bytes(b"left by the other stage")
    before = tree(out)
    rc, err = train(capsys, out)
    assert rc == 2 and len(err.strip().splitlines()) >= 1
    last = err.strip().splitlines()[-1]
    assert str(out) in last and "toy-two" in last and "--force" in last, last
    assert tree(out) == before
    rc, err = train(capsys, out, "--force")
    assert rc == 0, err
    after = tree(out)
    assert "encoder.safetensors" not in after
    assert tree(tmp_path / ".other.set-aside-1") == before  # moved aside, nothing deleted
    assert json.loads((out / "done.json").read_text())["stage"] == "toy-regression"
    assert sorted(p for p in after if p.startswith("checkpoints/")) == [
        f"checkpoints/step_00000004/{f}"
        for f in ("ema.safetensors", "meta.json", "model.safetensors", "state.pt")
    ]


def test_train_into_a_dataset_directory_is_refused(tmp_path, capsys):
    out = tmp_path / "demos"
    out.mkdir()
    (out / "manifest.json").write_text('{"episodes": []}\n')
    (out / "episode_000000.npz").write_bytes(b"npz")
    before = tree(out)
    rc, err = train(capsys, out)
    assert rc == 2
    last = err.strip().splitlines()[-1]
    assert str(out) in last and "dataset" in last, last
    assert tree(out) == before


def test_ensure_sets_aside_a_foreign_demos_directory_in_the_cache(tmp_path):
    from leapbot_lite.data.demos import generate_demos
    from leapbot_lite.data.episodes import read_manifest
    from leapbot_lite.data.stages import config

    over = {"demos": {"episodes": 1}}
    out = tmp_path / "artifacts" / "toy" / stage_key("demos", "toy", over)
    # `leapbot demos --out <the cache directory> --seed 3`: other settings, no stage record
    generate_demos(out, config("toy").world_config(), episodes=1, seed=3, progress=False)
    foreign = tree(out)
    assert ensure("demos", "toy", over, progress=False) == out
    assert read_manifest(out)["generator"]["seed"] == 0
    kept = [p for p in out.parent.iterdir() if p.name.startswith(f".{out.name}.set-aside")]
    assert len(kept) == 1 and tree(kept[0]) == foreign
    assert ensure("demos", "toy", over, progress=False) == out  # cached now


def test_weights_are_checked_against_done_json(tmp_path, capsys):
    out = tmp_path / "run"
    assert train(capsys, out)[0] == 0
    done = json.loads((out / "done.json").read_text())
    assert set(done["sha256"]) == {"model.safetensors", "ema.safetensors"}
    model = ToyRegressor(8, 32, 0.1)
    load_model_weights(model, out)
    path = out / "model.safetensors"
    data = bytearray(path.read_bytes())
    data[-3] ^= 0x01  # one bit of the last tensor's data: still a readable file
    path.write_bytes(bytes(data))
    with pytest.raises(CheckpointError) as e:
        load_model_weights(model, out)
    msg = str(e.value)
    assert str(path) in msg and "sha256" in msg and "\n" not in msg


def test_identical_runs_write_identical_weight_files(tmp_path, capsys):
    import subprocess
    import sys

    outs = [tmp_path / "a", tmp_path / "b"]
    for out in outs:  # separate processes: nothing shared but the inputs
        subprocess.run(
            [sys.executable, "-m", "leapbot_lite.cli", *ARGS, "--out", str(out)],
            check=True,
            capture_output=True,
        )
    a, b = ({k: v for k, v in tree(o).items() if k.endswith(".safetensors")} for o in outs)
    assert len(a) == 4 and a == b


def test_no_lock_file_is_left_and_builders_still_serialise(tmp_path, capsys):
    out = tmp_path / "run"
    assert train(capsys, out)[0] == 0
    assert not [p.name for p in tmp_path.iterdir() if p.name.endswith(".lock")]

    inside, overlaps = [], []

    def worker():
        for _ in range(6):
            with stage_lock(tmp_path / "shared"):
                inside.append(1)
                if len(inside) > 1:
                    overlaps.append(len(inside))
                time.sleep(0.005)
                inside.pop()

    threads = [threading.Thread(target=worker) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert overlaps == []
    assert not [p.name for p in tmp_path.iterdir() if p.name.endswith(".lock")]


def test_ensure_rebuilds_no_lock_left(tmp_path, monkeypatch):
    monkeypatch.setattr(pipeline, "STAGES", {"toy-regression": pipeline.STAGES["toy-regression"]})
    out = ensure("toy-regression", "toy", {"toy-regression": {"train.steps": 2}}, progress=False)
    assert not [p.name for p in out.parent.iterdir() if p.name.endswith(".lock")]


def test_lock_refusal_names_the_directory(tmp_path):
    with stage_lock(tmp_path / "x"):
        with pytest.raises(ConfigError, match=str(tmp_path / "x")):
            with stage_lock(tmp_path / "x", wait=False):
                pass
    with stage_lock(tmp_path / "x", wait=False):
        pass



def test_ensure_does_not_trust_a_done_json_of_other_settings(tmp_path, capsys):
    over = {"toy-regression": {"train.steps": 2}}
    out = tmp_path / "artifacts" / "toy" / stage_key("toy-regression", "toy", over)
    assert train(capsys, out, "--set", "train.steps=3")[0] == 0  # by hand, into the cache directory
    assert ensure("toy-regression", "toy", over, progress=False) == out
    assert json.loads((out / "done.json").read_text())["config"]["train"]["steps"] == 2
    aside = out.parent / f".{out.name}.set-aside-1"
    assert json.loads((aside / "done.json").read_text())["config"]["train"]["steps"] == 3
    (out / "done.json").write_text("{not json")
    assert ensure("toy-regression", "toy", over, progress=False) == out
    assert (out.parent / f".{out.name}.set-aside-2" / "done.json").read_text() == "{not json"


def test_a_build_refused_by_its_own_checks_leaves_nothing(tmp_path, capsys, monkeypatch):
    """A ``ConfigError`` raised inside a stage's build (say, a field only the data can check)
    is a refusal: the ``stage.json`` written before the build, and the directory it created,
    are removed; a resumed directory keeps the record it had."""
    from leapbot_lite.engine import toy

    def refuse(ctx):
        raise ConfigError("heldout_episodes: expected < 3, got 5")

    monkeypatch.setattr(toy, "build", refuse)
    fresh = tmp_path / "fresh"
    rc, err = train(capsys, fresh)
    assert rc == 2 and "heldout_episodes" in err.strip().splitlines()[-1]
    assert not fresh.exists()
    (tmp_path / "kept").mkdir()
    (tmp_path / "kept" / "notes.txt").write_text("mine\n")
    before = tree(tmp_path / "kept")
    assert train(capsys, tmp_path / "kept")[0] == 2
    assert tree(tmp_path / "kept") == before
