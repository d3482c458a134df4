"""Episode format: round trip, reproducible bytes, clear errors for bad files."""

import io
import json
import zipfile

import numpy as np
import pytest

from leapbot_lite.config import ConfigError
from leapbot_lite.data.episodes import (
    ARRAY_KEYS,
    FORMAT_NAME,
    EpisodeDir,
    EpisodeError,
    encode_episode,
    read_episode,
    read_manifest,
    write_episode,
)
from tests.data_synthetic import (
    SyntheticAgent,
    SyntheticConfig,
    SyntheticEnv,
    synthetic_rollout,
)


def _ep(seed=3):
    env = SyntheticEnv(SyntheticConfig())
    return synthetic_rollout(env, SyntheticAgent(env), seed)


def test_round_trip(tmp_path):
    ep = _ep()
    ep["meta"]["perturbation"] = {"lighting": 0.5}
    path = tmp_path / "episode_000000.npz"
    info = write_episode(path, ep)
    assert info["bytes"] == path.stat().st_size
    back = read_episode(path)
    for k in ARRAY_KEYS:
        assert back[k].dtype == np.asarray(ep[k]).dtype or k in ("third", "wrist")
        np.testing.assert_array_equal(back[k], ep[k])
    m = back["meta"]
    assert m["format"] == FORMAT_NAME and m["format_version"] == 1
    assert m["steps"] == len(ep["actions"])
    assert m["perturbation"] == {"lighting": 0.5}
    assert m["instruction"] == ep["meta"]["instruction"] and m["seed"] == 3
    # a subset of keys loads only those
    assert set(read_episode(path, keys=("actions",))) == {"actions", "meta"}
    # the file is a plain npz readable by numpy without pickle
    with np.load(path, allow_pickle=False) as npz:
        assert json.loads(str(npz["meta"][()]))["seed"] == 3


def test_bytes_are_reproducible_and_timestamp_free():
    a, b = encode_episode(_ep()), encode_episode(_ep())
    assert a == b
    with zipfile.ZipFile(io.BytesIO(a)) as zf:
        assert {i.date_time for i in zf.infolist()} == {(1980, 1, 1, 0, 0, 0)}
        assert all(i.compress_type == zipfile.ZIP_DEFLATED for i in zf.infolist())
    assert encode_episode(_ep(seed=4)) != a


def test_truncated_file_names_it(tmp_path):
    path = tmp_path / "episode_000000.npz"
    write_episode(path, _ep())
    data = path.read_bytes()
    for cut in (len(data) // 2, len(data) - 10, 100):
        path.write_bytes(data[:cut])
        with pytest.raises(EpisodeError, match="episode_000000.npz"):
            read_episode(path)


def test_corrupt_member_is_detected(tmp_path):
    path = tmp_path / "episode_000001.npz"
    write_episode(path, _ep())
    data = bytearray(path.read_bytes())
    data[200] ^= 0xFF  # inside the first member's compressed data
    path.write_bytes(bytes(data))
    with pytest.raises(EpisodeError, match="episode_000001.npz.*corrupt"):
        read_episode(path)


def test_foreign_files_are_rejected(tmp_path):
    text = tmp_path / "notes.npz"
    text.write_text("hello")
    with pytest.raises(EpisodeError, match="notes.npz.*not a leapbot-episodes"):
        read_episode(text)
    other = tmp_path / "other.npz"
    np.savez(other, x=np.zeros(3))
    with pytest.raises(EpisodeError, match="other.npz.*no 'meta'"):
        read_episode(other)
    wrong = tmp_path / "wrong.npz"
    np.savez(wrong, meta=np.array(json.dumps({"format": "someone-else"})))
    with pytest.raises(EpisodeError, match="wrong.npz.*format='someone-else'"):
        read_episode(wrong)
    with pytest.raises(EpisodeError, match="missing.npz.*does not exist"):
        read_episode(tmp_path / "missing.npz")
    assert issubclass(EpisodeError, ConfigError)


def test_bad_shapes_are_rejected_on_write(tmp_path):
    ep = _ep()
    ep["actions"] = ep["actions"][:, :6]
    with pytest.raises(EpisodeError, match="'actions'.*\\(T, 7\\)"):
        encode_episode(ep)
    ep = _ep()
    ep["tcp"] = ep["tcp"][:-1]
    with pytest.raises(EpisodeError, match="'tcp'.*rows"):
        encode_episode(ep)
    ep = _ep()
    del ep["meta"]["instruction"]
    with pytest.raises(EpisodeError, match="instruction"):
        encode_episode(ep)


def test_manifest_errors(tmp_path):
    with pytest.raises(EpisodeError, match="manifest.json.*no manifest"):
        EpisodeDir(tmp_path)
    (tmp_path / "manifest.json").write_text("{not json")
    with pytest.raises(EpisodeError, match="manifest.json.*corrupt"):
        read_manifest(tmp_path)
    (tmp_path / "manifest.json").write_text(json.dumps({"format": "x", "episodes": []}))
    with pytest.raises(EpisodeError, match="not a leapbot-episodes manifest"):
        EpisodeDir(tmp_path)
    (tmp_path / "manifest.json").write_text(
        json.dumps({"format": FORMAT_NAME, "format_version": 99, "episodes": []})
    )
    with pytest.raises(EpisodeError, match="format_version"):
        EpisodeDir(tmp_path)


def _dataset(tmp_path, n=2):
    from leapbot_lite.data.episodes import episode_filename, new_manifest, write_manifest

    m = new_manifest({"seed": 0}, "synthetic-9")
    for i in range(n):
        ep = _ep(seed=i)
        info = write_episode(tmp_path / episode_filename(i), ep)
        m["episodes"].append(dict(index=i, file=episode_filename(i), seed=i,
                                  steps=len(ep["actions"]), success=True, failure_reason=None,
                                  instruction="x", **info))
    write_manifest(tmp_path, m)
    return json.loads((tmp_path / "manifest.json").read_text())


def _one_line_error(tmp_path, manifest, match):
    (tmp_path / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(EpisodeError, match=match) as e:
        EpisodeDir(tmp_path)
    assert "\n" not in str(e.value) and "manifest.json" in str(e.value)
    return str(e.value)


@pytest.mark.parametrize(
    "change, match",
    [
        ({"file": "../outside.npz"}, r"episodes\[1\].*file.*episode_000001.npz.*'\.\./outside"),
        ({"file": "/etc/passwd"}, r"episodes\[1\].*file.*'/etc/passwd'"),
        ({"file": "sub/episode_000001.npz"}, r"episodes\[1\].*file"),
        ({"index": "1"}, r"episodes\[1\].*index.*an int.*'1'"),
        ({"index": True}, r"episodes\[1\].*index.*an int.*True"),
        ({"index": 1.0}, r"episodes\[1\].*index.*an int"),
        ({"index": -1}, r"episodes\[1\].*index"),
        ({"index": 0, "file": "episode_000000.npz"}, r"episodes\[1\].*index.*unique.*0"),
        ({"steps": "7"}, r"episodes\[1\].*steps"),
        ({"success": "yes"}, r"episodes\[1\].*success"),
    ],
)
def test_manifest_entries_are_validated(tmp_path, change, match):
    m = _dataset(tmp_path)
    m["episodes"][1].update(change)
    _one_line_error(tmp_path, m, match)


def test_manifest_entry_missing_keys_and_non_objects(tmp_path):
    m = _dataset(tmp_path)
    del m["episodes"][0]["file"]
    _one_line_error(tmp_path, m, r"episodes\[0\].*missing.*file")
    m = _dataset(tmp_path)
    del m["episodes"][1]["index"]
    _one_line_error(tmp_path, m, r"episodes\[1\].*missing.*index")
    m = _dataset(tmp_path)
    m["episodes"][1] = "episode_000001.npz"
    _one_line_error(tmp_path, m, r"episodes\[1\].*an object.*str")
    for top in ([1, 2], "text", 3, None):
        _one_line_error(tmp_path, top, "not a leapbot-episodes manifest")
    for text in (b"\xff\xfe not json", b"[" * 100000, b'{"format": ' + b"9" * 5000 + b"}"):
        (tmp_path / "manifest.json").write_bytes(text)
        with pytest.raises(EpisodeError, match="manifest.json.*corrupt") as e:
            EpisodeDir(tmp_path)
        assert "\n" not in str(e.value)


def test_valid_manifest_still_reads(tmp_path):
    _dataset(tmp_path, 3)
    d = EpisodeDir(tmp_path)
    assert len(d) == 3 and d.file(2).name == "episode_000002.npz"
    d.episode(2)
