"""Demo generation with the synthetic backend: resume, determinism, refusal to mix settings."""

import json

import pytest

from leapbot_lite.data.demos import generate_demos
from leapbot_lite.data.episodes import EpisodeDir, EpisodeError, episode_filename
from tests.data_synthetic import SyntheticConfig, synthetic_backend

CFG = SyntheticConfig()


def _gen(out, n, seed=0, **kw):
    return generate_demos(
        out, CFG, episodes=n, seed=seed, progress=False, backend=synthetic_backend(), **kw
    )


def _files(d):
    return {p.name: p.read_bytes() for p in sorted(d.iterdir()) if p.is_file()}


def test_generate_summary_and_directory(tmp_path):
    s = _gen(tmp_path, 6, seed=10)
    d = EpisodeDir(tmp_path)
    assert len(d) == 6 and s["episodes"] == 6 and s["generated"] == 6 and s["skipped"] == 0
    # every episode is stored; success follows the synthetic rule (seed % 4 == 0 fails)
    assert [d.meta(i)["seed"] for i in range(6)] == list(range(10, 16))
    assert d.successful() == [i for i in range(6) if (10 + i) % 4]
    assert s["successes"] == len(d.successful())
    assert s["success_rate"] == pytest.approx(len(d.successful()) / 6)
    assert s["failure_reasons"] == {"timeout": 6 - s["successes"]}
    assert s["steps"] == sum(d.lengths()) and s["frames"] == 2 * s["steps"]
    assert s["frames_per_s"] > 0
    ep = d.episode(2)
    assert ep["meta"]["seed"] == 12 and len(ep["actions"]) == d.meta(2)["steps"]


def test_resume_after_interruption_keeps_done_files(tmp_path):
    _gen(tmp_path, 3)
    before = _files(tmp_path)
    mtimes = {i: (tmp_path / episode_filename(i)).stat().st_mtime_ns for i in range(3)}
    # simulate a kill: a stray temp file from an in-flight write, and an episode file written
    # after the last manifest update is lost half-way (truncated)
    (tmp_path / ".episode_000003.npz.abc123.tmp").write_bytes(b"partial")
    s = _gen(tmp_path, 5)
    assert s["skipped"] == 3 and s["generated"] == 2
    d = EpisodeDir(tmp_path)
    assert len(d) == 5 and [d.meta(i)["seed"] for i in range(5)] == list(range(5))
    for i in range(3):
        assert (tmp_path / episode_filename(i)).read_bytes() == before[episode_filename(i)]
        assert (tmp_path / episode_filename(i)).stat().st_mtime_ns == mtimes[i]
    for i in range(5):
        d.episode(i)  # all valid
    # the resumed directory is byte-identical to an uninterrupted run
    fresh = tmp_path.parent / "fresh"
    _gen(fresh, 5)
    got, want = _files(tmp_path), _files(fresh)
    assert got == want  # the stray temp file is removed on resume


def test_resume_regenerates_truncated_and_adopts_unlisted(tmp_path):
    _gen(tmp_path, 4)
    good = (tmp_path / episode_filename(3)).read_bytes()
    # episode 1 got truncated; episode 3 was written but the manifest update was lost
    p1 = tmp_path / episode_filename(1)
    p1.write_bytes(p1.read_bytes()[:50])
    m = json.loads((tmp_path / "manifest.json").read_text())
    m["episodes"] = [e for e in m["episodes"] if e["index"] != 3]
    (tmp_path / "manifest.json").write_text(json.dumps(m))
    s = _gen(tmp_path, 4)
    assert s["generated"] == 1 and s["skipped"] == 3
    assert (tmp_path / episode_filename(3)).read_bytes() == good
    d = EpisodeDir(tmp_path)
    assert len(d) == 4
    d.episode(1)


def test_same_seed_same_bytes(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    _gen(a, 4, seed=7)
    _gen(b, 4, seed=7)
    assert _files(a) == _files(b)
    c = tmp_path / "c"
    _gen(c, 4, seed=8)
    assert _files(c)[episode_filename(0)] != _files(a)[episode_filename(0)]


def test_refuses_to_mix_settings(tmp_path):
    _gen(tmp_path, 2, seed=0)
    with pytest.raises(EpisodeError, match="other settings.*seed"):
        _gen(tmp_path, 3, seed=1)
    with pytest.raises(EpisodeError, match="perturbation"):
        _gen(tmp_path, 3, seed=0, perturb={"lighting": 0.5})


def test_resumes_a_manifest_that_records_forced_misses_off(tmp_path):
    """Manifests written before forced misses were removed list ``miss_p`` and ``miss_pan``
    under ``action_noise``: off (``miss_p = 0``) they resume, on they are refused."""
    from leapbot_lite.data.demos import Backend
    from tests.data_synthetic import SyntheticAgent, SyntheticEnv, synthetic_rollout

    backend = Backend(SyntheticEnv, SyntheticAgent,
                      lambda env, agent, seed, noise=None, **kw: synthetic_rollout(env, agent, seed,
                                                                                    **kw))
    noise = {"sigma": 0.04, "p_start": 0.05}

    def gen(n):
        return generate_demos(tmp_path, CFG, episodes=n, progress=False, backend=backend,
                              action_noise=noise)

    gen(2)
    path = tmp_path / "manifest.json"
    man = json.loads(path.read_text())
    man["generator"]["action_noise"].update(miss_p=0.0, miss_pan=0.15)
    path.write_text(json.dumps(man))
    assert gen(3)["skipped"] == 2
    man["generator"]["action_noise"]["miss_p"] = 0.25
    path.write_text(json.dumps(man))
    with pytest.raises(EpisodeError, match="other settings.*miss_p"):
        gen(3)


def test_perturbation_is_recorded(tmp_path):
    _gen(tmp_path, 2, perturb={"lighting": 0.5, "camera": 1})
    d = EpisodeDir(tmp_path)
    assert d.manifest["generator"]["perturbation"] == {"camera": 1.0, "lighting": 0.5}
    assert d.episode(0)["meta"]["perturb_request"] == {"camera": 1.0, "lighting": 0.5}


def test_bad_arguments(tmp_path):
    from leapbot_lite.config import ConfigError

    with pytest.raises(ConfigError, match="episodes"):
        _gen(tmp_path, 0)
    with pytest.raises(ConfigError, match="seed"):
        _gen(tmp_path, 1, seed=-1)


def test_parallel_workers_write_the_same_bytes(tmp_path):
    a, b = tmp_path / "serial", tmp_path / "parallel"
    _gen(a, 5, seed=3)
    _gen(b, 2, seed=3)  # a partial directory, finished by two worker processes
    s = _gen(b, 5, seed=3, workers=2)
    assert s["generated"] == 3 and s["skipped"] == 2
    assert _files(a) == _files(b)


def _sha256s(d):
    import hashlib

    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(d.iterdir())}


def _corrupt_member(path, member):
    """Flip bytes in the middle of one member's compressed data (the others stay readable)."""
    import zipfile

    with zipfile.ZipFile(path) as zf:
        info = zf.getinfo(member)
    data = bytearray(path.read_bytes())
    name_len, extra_len = int.from_bytes(data[info.header_offset + 26:info.header_offset + 28],
                                         "little"), int.from_bytes(
        data[info.header_offset + 28:info.header_offset + 30], "little")
    start = info.header_offset + 30 + name_len + extra_len
    mid = start + info.compress_size // 2
    data[mid:mid + 4] = bytes(b ^ 0xFF for b in data[mid:mid + 4])
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("member", ["qpos.npy", "third.npy", "meta.npy"])
def test_resume_regenerates_an_episode_with_one_corrupt_member(tmp_path, member):
    from leapbot_lite.data.episodes import read_episode

    fresh = tmp_path / "fresh"
    _gen(fresh, 4)
    out = tmp_path / "out"
    _gen(out, 4)
    p = out / episode_filename(2)
    _corrupt_member(p, member)
    with pytest.raises(EpisodeError):
        read_episode(p)
    s = _gen(out, 4)
    assert s["generated"] == 1 and s["skipped"] == 3
    assert _sha256s(out) == _sha256s(fresh)  # every file, the manifest included


def test_resume_removes_temp_files_of_a_killed_writer(tmp_path):
    _gen(tmp_path, 2)
    for name in (".episode_000002.npz.abc123.tmp", ".manifest.json.x1y2.tmp"):
        (tmp_path / name).write_bytes(b"partial")
    _gen(tmp_path, 3)
    fresh = tmp_path.parent / "fresh_tmp"
    _gen(fresh, 3)
    assert _sha256s(tmp_path) == _sha256s(fresh)
