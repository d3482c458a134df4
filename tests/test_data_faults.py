"""What users type and what files hold: no code runs, nothing finished is destroyed, no hang.

* a crafted episode file with a pickled object is refused by every reader, and runs nothing;
* ``leapbot demos`` refuses bad options, a file as ``--out``, a foreign directory and a
  directory another run is writing, in one line, with exit code 2 and nothing changed on disk;
* its worker processes die with it, and a run killed at random moments and resumed writes the
  same bytes as an uninterrupted one.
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

import numpy as np
import pytest

from leapbot_lite.config import ConfigError
from leapbot_lite.data.episodes import (
    EpisodeError,
    episode_filename,
    new_manifest,
    read_episode,
    write_manifest,
)

ROOT = Path(__file__).resolve().parent.parent
LEAPBOT = [sys.executable, "-m", "leapbot_lite.cli"]


class _Marker:
    """Unpickling this creates the directory ``path``: proof that a pickle ran."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return (os.mkdir, (self.path,))


def _crafted_dataset(d: Path, marker: Path) -> Path:
    """A demos directory whose episode 0 holds pickled objects in place of its arrays."""
    d.mkdir()
    meta = {"format": "leapbot-episodes", "format_version": 1, "instruction": "x",
            "success": True, "failure_reason": None, "seed": 0, "perturbation": {},
            "model_signature": "s", "control_hz": 10, "steps": 1}
    evil = np.array([_Marker(marker)], dtype=object)
    np.savez(d / episode_filename(0), meta=np.array(json.dumps(meta)), third=evil, wrist=evil,
             qpos=evil, actions=evil, proprio=evil, tcp=evil)
    m = new_manifest({"seed": 0}, "s")
    m["episodes"] = [dict(index=0, file=episode_filename(0), seed=0, steps=1, success=True,
                          failure_reason=None, instruction="put the banana in the basket",
                          bytes=1, sha256="0")]
    write_manifest(d, m)
    return d / episode_filename(0)


def _refused_without_running(fn, marker):
    with pytest.raises(EpisodeError) as e:
        fn()
    assert "\n" not in str(e.value) and episode_filename(0) in str(e.value)
    assert not marker.exists(), "unpickling ran code from the episode file"


def test_pickled_episode_is_refused_by_read_episode(tmp_path):
    marker = tmp_path / "ran"
    path = _crafted_dataset(tmp_path / "demos", marker)
    _refused_without_running(lambda: read_episode(path), marker)
    _refused_without_running(lambda: read_episode(path, keys=("qpos",)), marker)


def test_pickled_episode_is_refused_by_diagnose(tmp_path):
    pytest.importorskip("leapbot_lite.sim")
    from experiments.diagnose import demo_first_frames

    marker = tmp_path / "ran"
    _crafted_dataset(tmp_path / "demos", marker)
    _refused_without_running(lambda: demo_first_frames(tmp_path / "demos", 1), marker)


def test_pickled_episode_is_refused_by_binding(tmp_path):
    """``experiments.binding`` takes the demos path from ``latents.json``."""
    pytest.importorskip("leapbot_lite.sim")
    import torch
    from safetensors.torch import save_file

    from experiments.binding import first_frames

    marker = tmp_path / "ran"
    _crafted_dataset(tmp_path / "demos", marker)
    lat = tmp_path / "latents"
    lat.mkdir()
    (lat / "latents.json").write_text(json.dumps({
        "sources": {"demos": {"path": str(tmp_path / "demos")}, "encoder": {"path": "enc"}},
        "config": {"views": ["wrist"]}}))
    save_file({"frame_step": torch.zeros(1, dtype=torch.int64),
               "frame_episode": torch.zeros(1, dtype=torch.int64),
               "frames": torch.zeros(1, 1, 1, 1, 1, 2)}, str(lat / "latents.safetensors"))
    _refused_without_running(lambda: first_frames(lat), marker)


def test_viewer_refuses_a_manifest_pointing_outside_the_dataset(tmp_path):
    from leapbot_lite.data.episodes import write_episode
    from tests.data_synthetic import (
        SyntheticAgent,
        SyntheticConfig,
        SyntheticEnv,
        synthetic_rollout,
    )
    from leapbot_lite.viewer.episodes import EpisodeSource

    env = SyntheticEnv(SyntheticConfig())
    info = write_episode(tmp_path / "outside.npz", synthetic_rollout(env, SyntheticAgent(env), 0))
    d = tmp_path / "demos"
    d.mkdir()
    m = new_manifest({"seed": 0}, env.model_signature())
    m["episodes"] = [dict(index=0, file="../outside.npz", seed=0, steps=5, success=True,
                          failure_reason=None, instruction="x", **info)]
    write_manifest(d, m)
    with pytest.raises(ConfigError, match=r"episodes\[0\]: file") as e:
        EpisodeSource(d)
    assert "\n" not in str(e.value)


# ----------------------------------------------------------------------------- the CLI


def _tree(root: Path) -> dict:
    """Every path under ``root`` -> (sha256 or 'dir', mode, mtime_ns)."""
    out = {}
    for p in sorted(root.rglob("*")):
        st = p.lstat()
        kind = "dir" if p.is_dir() else hashlib.sha256(p.read_bytes()).hexdigest()
        out[str(p.relative_to(root))] = (kind, st.st_mode, st.st_mtime_ns)
    return out


def _leapbot(argv, capsys):
    from leapbot_lite.cli import main

    rc = main(argv)
    return rc, capsys.readouterr().err


BASE = ["demos", "--episodes", "1", "--workers", "1", "--no-progress", "--json"]


@pytest.mark.parametrize(
    "args, named",
    [
        (["--set", "image_size"], "--set"),
        (["--set", "image_size=abc"], "image_size"),
        (["--set", "physics_timestep=abc"], "physics_timestep"),
        (["--set", "fruits=5"], "fruits"),
        (["--set", "nosuch=1"], "nosuch"),
        (["--set", "image_size=8"], "image_size"),
        (["--perturb", "lighting"], "--perturb"),
        (["--perturb", "lighting=abc"], "--perturb lighting"),
        (["--perturb", "lighting=2"], "--perturb lighting"),
        (["--perturb", "gravity=1"], "--perturb"),
        (["--episodes", "0"], "episodes"),
        (["--seed", "-1"], "seed"),
        (["--workers", "0"], "--workers"),
    ],
)
def test_bad_options_are_one_line_and_change_nothing(tmp_path, capsys, args, named):
    pytest.importorskip("leapbot_lite.sim")
    out = tmp_path / "d"
    before = _tree(tmp_path)
    rc, err = _leapbot(BASE + ["--out", str(out)] + args, capsys)
    assert rc == 2, err
    assert len(err.strip().splitlines()) == 1 and named in err and "Traceback" not in err, err
    assert _tree(tmp_path) == before


def test_out_that_is_a_file_is_refused(tmp_path, capsys):
    pytest.importorskip("leapbot_lite.sim")
    f = tmp_path / "notes.txt"
    f.write_text("mine")
    before = _tree(tmp_path)
    for out in (f, f / "sub"):
        rc, err = _leapbot(BASE + ["--out", str(out)], capsys)
        assert rc == 2 and len(err.strip().splitlines()) == 1 and str(f) in err, err
        assert "--out" in err and "Traceback" not in err
    assert _tree(tmp_path) == before


def _training_stage_dir(d: Path) -> Path:
    (d / "checkpoints").mkdir(parents=True)
    (d / "checkpoints" / "step_000010.safetensors").write_bytes(b"\x00weights")
    (d / "config.json").write_text('{"stage": "policy"}\n')
    (d / "done.json").write_text('{"stage": "policy"}\n')
    return d


def test_foreign_directory_is_refused_unless_forced(tmp_path, capsys):
    pytest.importorskip("leapbot_lite.sim")
    d = _training_stage_dir(tmp_path / "policy-abc")
    before = _tree(tmp_path)
    rc, err = _leapbot(BASE + ["--out", str(d), "--set", "image_size=32"], capsys)
    assert rc == 2 and len(err.strip().splitlines()) == 1, err
    assert str(d) in err and "config.json" in err and "done.json" in err and "--force" in err
    assert _tree(tmp_path) == before
    other = tmp_path / "other"  # any other file counts too
    other.mkdir()
    (other / "notes.txt").write_text("x")
    rc, err = _leapbot(BASE + ["--out", str(other)], capsys)
    assert rc == 2 and "notes.txt" in err, err
    # --force writes the dataset beside the files, which stay as they were
    kept = {k: v for k, v in _tree(d).items()}
    rc, err = _leapbot(BASE + ["--out", str(d), "--set", "image_size=32", "--force"], capsys)
    assert rc == 0, err
    after = _tree(d)
    assert all(after[k] == v for k, v in kept.items())
    assert (d / "manifest.json").is_file() and (d / episode_filename(0)).is_file()


def test_dataset_with_other_settings_is_refused(tmp_path, capsys):
    pytest.importorskip("leapbot_lite.sim")
    d = tmp_path / "d"
    rc, _ = _leapbot(BASE + ["--out", str(d), "--set", "image_size=32", "max_steps=5"], capsys)
    assert rc == 0
    before = _tree(tmp_path)
    rc, err = _leapbot(BASE + ["--out", str(d), "--set", "image_size=32", "max_steps=6"], capsys)
    assert rc == 2 and "other settings" in err and "max_steps" in err, err
    assert len(err.strip().splitlines()) == 1
    assert {k: v for k, v in _tree(tmp_path).items() if ".lock" not in k} == before


def test_second_run_on_the_same_directory_is_refused(tmp_path, capsys):
    pytest.importorskip("leapbot_lite.sim")
    from leapbot_lite.engine.pipeline import stage_lock

    d = tmp_path / "d"
    with stage_lock(d, wait=False):  # another run holds the directory
        rc, err = _leapbot(BASE + ["--out", str(d), "--set", "image_size=32"], capsys)
        assert rc == 2 and len(err.strip().splitlines()) == 1 and str(d) in err, err
        assert "another process" in err or "lock" in err
        assert not d.exists()


# ----------------------------------------------------------------------------- processes


def _children(pid: int) -> set[int]:
    out = set()
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                stat = (p / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.add(int(p.name))
    return out


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"  # a zombie has exited


SLOW_BACKEND = '''
import os, time
from pathlib import Path
from leapbot_lite.data.demos import Backend
from tests.data_synthetic import SyntheticAgent, SyntheticEnv, synthetic_rollout

def slow_rollout(env, agent, seed, **kw):
    Path(os.environ["H1DATA_STARTED"], str(os.getpid())).touch()
    time.sleep(60)
    return synthetic_rollout(env, agent, seed, **kw)

if __name__ == "__main__":
    import sys
    from leapbot_lite.data.demos import generate_demos
    from tests.data_synthetic import SyntheticConfig
    generate_demos(sys.argv[1], SyntheticConfig(), episodes=4, progress=False, workers=2,
                   backend=Backend(SyntheticEnv, SyntheticAgent, slow_rollout))
'''


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
def test_workers_die_with_a_killed_parent(tmp_path):
    script = tmp_path / "slow_demos.py"
    script.write_text(SLOW_BACKEND)
    started = tmp_path / "started"
    started.mkdir()
    env = {**os.environ, "H1DATA_STARTED": str(started),
           "PYTHONPATH": os.pathsep.join([str(ROOT), str(tmp_path)])}
    proc = subprocess.Popen([sys.executable, str(script), str(tmp_path / "out")], env=env,
                            start_new_session=True)
    try:
        t0 = time.monotonic()
        while len(list(started.iterdir())) < 2:
            assert time.monotonic() - t0 < 30, "the workers never started"
            assert proc.poll() is None, "the demos run ended early"
            time.sleep(0.05)
        workers = {int(p.name) for p in started.iterdir()}
        assert workers <= _children(proc.pid)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        t0 = time.monotonic()
        while any(_alive(w) for w in workers) and time.monotonic() - t0 < 5:
            time.sleep(0.05)
        assert not [w for w in workers if _alive(w)], "worker processes outlived their parent"
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait()


def _sha256s(d: Path) -> dict:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(d.iterdir())}


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
def test_demos_killed_five_times_and_resumed_writes_the_same_bytes(tmp_path):
    pytest.importorskip("leapbot_lite.sim")
    env = {**os.environ, "LEAPBOT_SCALE": "toy", "LEAPBOT_PROGRESS": "0", "OMP_NUM_THREADS": "1",
           "PYTHONPATH": str(ROOT)}
    args = ["demos", "--episodes", "12", "--workers", "2", "--no-progress", "--json"]

    def run(out, **kw):
        return subprocess.Popen(LEAPBOT + args + ["--out", str(out)], env=env,
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                start_new_session=True, **kw)

    ref = run(tmp_path / "ref")
    assert ref.wait(timeout=60) == 0, ref.stderr.read().decode()
    want = _sha256s(tmp_path / "ref")
    out = tmp_path / "killed"
    rng = random.Random(0)
    killed = 0
    for _ in range(5):
        before = set(out.iterdir()) if out.exists() else set()
        proc = run(out)
        t0 = time.monotonic()  # kill at a random moment after this run starts writing
        while proc.poll() is None and time.monotonic() - t0 < 30:
            if out.exists() and set(out.iterdir()) - before:
                break
            time.sleep(0.01)
        time.sleep(rng.uniform(0.0, 0.4))
        if proc.poll() is None:
            workers = _children(proc.pid)
            proc.send_signal(signal.SIGKILL)  # the parent only, like ``kill -9 PID``
            killed += 1
            proc.wait()
            t0 = time.monotonic()
            while any(_alive(w) for w in workers) and time.monotonic() - t0 < 5:
                time.sleep(0.05)
            assert not [w for w in workers if _alive(w)], "workers outlived the killed run"
        else:
            assert proc.returncode == 0, proc.stderr.read().decode()
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    assert killed >= 3, f"only {killed} of 5 kills landed mid-run"
    proc = run(out)
    assert proc.wait(timeout=60) == 0, proc.stderr.read().decode()
    assert _sha256s(out) == want


def test_demos_out_records_the_presets_action_noise(tmp_path, capsys, monkeypatch):
    """``leapbot demos --out DIR`` generates what the pipeline's stage would: the preset's DART
    noise reaches the generator (its manifest records it)."""
    from leapbot_lite.data import stages
    from leapbot_lite.data.episodes import read_manifest

    monkeypatch.setitem(stages.ACTION_NOISE, "toy", {"sigma": 0.04, "p_start": 0.05})
    out = tmp_path / "noisy"
    rc, err = _leapbot(BASE + ["--out", str(out), "--set", "image_size=32", "max_steps=5"], capsys)
    assert rc == 0, err
    noise = read_manifest(out)["generator"]["action_noise"]
    assert noise["sigma"] == 0.04 and noise["p_start"] == 0.05


def test_demos_without_out_sets_a_foreign_cache_directory_aside(tmp_path, capsys, monkeypatch):
    """Without ``--out`` the command builds the pipeline's own cache entry: a directory there
    that it did not build (here a dataset of another seed) is moved aside, not resumed."""
    from leapbot_lite.engine.pipeline import stage_key

    monkeypatch.setenv("LEAPBOT_ARTIFACTS", str(tmp_path / "art"))
    argv = BASE + ["--set", "image_size=32", "max_steps=5"]
    key = stage_key("demos", "toy", {"demos": {"seed": 0, "perturb": {},
                                               "world": {"image_size": 32, "max_steps": 5},
                                               "episodes": 1}})
    cache = tmp_path / "art" / "toy" / key
    rc, err = _leapbot(BASE + ["--out", str(cache), "--seed", "3", "--set", "image_size=32",
                               "max_steps=5"], capsys)
    assert rc == 0, err
    foreign = _tree(cache)
    rc, err = _leapbot(argv, capsys)
    assert rc == 0, err
    assert (cache / "done.json").exists()
    assert _tree(tmp_path / "art" / "toy" / f".{key}.set-aside-1") == foreign
