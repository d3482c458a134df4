"""The on-disk episode format (``leapbot-episodes``): one ``.npz`` per episode plus a
``manifest.json`` (summary and guarantees: docs/episode_format.md).

**Episode file** (version :data:`FORMAT_VERSION`): a zip archive readable by ``numpy.load``
(``allow_pickle=False``), one ``.npy`` member per key. Row ``t`` of every array is the
observation *before* action ``t`` (``T`` = number of control steps)::

    third    (T, H, W, 3) uint8    third-person camera
    wrist    (T, H, W, 3) uint8    wrist camera
    proprio  (T, 7)       float32  6 joint positions (rad) + gripper opening in [0, 1]
    actions  (T, 7)       float32  6 joint targets (rad) + gripper command in [0, 1] (1 = closed)
    qpos     (T, nq)      float32  full MuJoCo ``qpos`` (for the viewer)
    tcp      (T, 3)       float32  tool-centre point in the world frame
    meta     ()           unicode  JSON object: :data:`META_KEYS`, ``format``, ``steps`` (= T),
                                   plus whatever else the rollout reported
    agent_info ()         unicode  optional JSON list, one entry per step (agent's step_info)

Files are byte-for-byte reproducible: fixed member order, zip timestamp (1980-01-01) and
permissions, deflate level :data:`COMPRESS_LEVEL`, JSON with sorted keys (``numpy.savez`` would
stamp the current time).

**Manifest**: the generator settings, the ``model_signature`` shared by every episode and one
entry per episode (:data:`_ENTRY_SPEC`); no timestamps. Episode files and the manifest are
written atomically (:mod:`leapbot_lite.io`). A truncated, corrupt or foreign file, or a bad
manifest, raises :class:`EpisodeError`, one line naming the file (and the manifest entry).
Nothing is ever unpickled: :func:`read_episode` is the one reader of episode files.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from leapbot_lite.config import ConfigError, check
from leapbot_lite.io import atomic_write_bytes, atomic_write_json

log = logging.getLogger(__name__)

FORMAT_NAME = "leapbot-episodes"
FORMAT_VERSION = 1
MANIFEST = "manifest.json"
COMPRESS_LEVEL = 1  # deflate level
_ZIP_TIME = (1980, 1, 1, 0, 0, 0)  # fixed member timestamp (the zip epoch): reproducible bytes

IMAGE_KEYS = ("third", "wrist")
ARRAY_KEYS = ("third", "wrist", "proprio", "actions", "qpos", "tcp")
# key -> (dtype, trailing shape; None = any length)
_SPEC: dict[str, tuple[np.dtype, tuple]] = {
    "third": (np.dtype(np.uint8), (None, None, 3)),
    "wrist": (np.dtype(np.uint8), (None, None, 3)),
    "proprio": (np.dtype(np.float32), (7,)),
    "actions": (np.dtype(np.float32), (7,)),
    "qpos": (np.dtype(np.float32), (None,)),
    "tcp": (np.dtype(np.float32), (3,)),
}
META_KEYS = (
    "instruction",
    "success",
    "failure_reason",
    "seed",
    "perturbation",
    "model_signature",
    "control_hz",
    "format_version",
)


class EpisodeError(ConfigError):
    """An episode file or directory is missing, truncated, corrupt or not ours."""


def episode_filename(index: int) -> str:
    """``episode_000042.npz`` for index 42."""
    return f"episode_{index:06d}.npz"


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (set, tuple)):
        return list(obj)
    raise TypeError(f"not JSON-serialisable: {type(obj).__name__}")


def dumps(obj: Any) -> str:
    """Canonical JSON (sorted keys, numpy scalars as Python numbers)."""
    return json.dumps(obj, sort_keys=True, default=_json_default)


# ----------------------------------------------------------------------------- writing


def encode_episode(ep: dict) -> bytes:
    """Serialise a rollout dict (arrays + ``meta``) to reproducible ``.npz`` bytes."""
    meta = json.loads(dumps(dict(ep.get("meta", {}))))  # plain JSON types only
    meta.update(format=FORMAT_NAME, format_version=FORMAT_VERSION, steps=len(ep["actions"]))
    missing = [k for k in META_KEYS if k not in meta]
    if missing:
        raise EpisodeError(f"episode meta: expected keys {list(META_KEYS)}, missing {missing}")
    arrays = {}
    for key in ARRAY_KEYS:
        if key not in ep or ep[key] is None:
            raise EpisodeError(f"episode: missing array {key!r} (rollout with record=True?)")
        arrays[key] = np.ascontiguousarray(ep[key], dtype=_SPEC[key][0])
    _validate(arrays, meta, "<episode being written>")
    arrays["meta"] = np.array(dumps(meta))
    info = ep.get("agent_info")
    if info:
        try:
            arrays["agent_info"] = np.array(dumps(list(info)))
        except TypeError:
            log.warning("agent_info is not JSON-serialisable; not stored")
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED, allowZip64=True) as zf:
        for key, arr in arrays.items():
            member = io.BytesIO()
            np.lib.format.write_array(member, arr, allow_pickle=False)
            zinfo = zipfile.ZipInfo(f"{key}.npy", date_time=_ZIP_TIME)
            zinfo.external_attr = 0o644 << 16
            zf.writestr(zinfo, member.getvalue(), zipfile.ZIP_DEFLATED, COMPRESS_LEVEL)
    return buf.getvalue()


def write_episode(path: str | Path, ep: dict) -> dict:
    """Write ``ep`` atomically to ``path``; returns ``{bytes, sha256}`` for the manifest."""
    data = encode_episode(ep)
    atomic_write_bytes(path, data)
    return {"bytes": len(data), "sha256": hashlib.sha256(data).hexdigest()}


# ----------------------------------------------------------------------------- reading


def _validate(arrays: dict, meta: dict, where: str) -> None:
    T = None
    for key, arr in arrays.items():
        dtype, trail = _SPEC[key]
        if arr.dtype != dtype:
            raise EpisodeError(f"{where}: {key!r}: expected dtype {dtype}, got {arr.dtype}")
        ok = arr.ndim == 1 + len(trail) and all(
            s is None or s == a for s, a in zip(trail, arr.shape[1:])
        )
        if not ok:
            want = "(T, " + ", ".join("*" if s is None else str(s) for s in trail) + ")"
            raise EpisodeError(f"{where}: {key!r}: expected shape {want}, got {arr.shape}")
        if T is None:
            T = arr.shape[0]
        elif arr.shape[0] != T:
            raise EpisodeError(
                f"{where}: {key!r}: expected {T} rows like the other arrays, got {arr.shape[0]}"
            )
    views = [arrays[k].shape[1:] for k in IMAGE_KEYS if k in arrays]
    if len(views) == 2 and views[0] != views[1]:
        raise EpisodeError(f"{where}: third and wrist images differ in size: {views}")
    if T is not None and T < 1:
        raise EpisodeError(f"{where}: expected at least 1 step, got 0")
    if "steps" in meta and T is not None and meta["steps"] != T:
        raise EpisodeError(f"{where}: meta steps={meta['steps']} but arrays have {T} rows")


def _check_format(obj: Any, where: str, what: str, hint: str = "") -> None:
    """``obj`` is a JSON object of this format, of a version this reader knows."""
    if not isinstance(obj, dict) or obj.get("format") != FORMAT_NAME:
        fmt = obj.get("format") if isinstance(obj, dict) else type(obj).__name__
        raise EpisodeError(f"{where}: not a {FORMAT_NAME} {what} (format={fmt!r})")
    version = obj.get("format_version")
    if not isinstance(version, int) or version > FORMAT_VERSION:
        raise EpisodeError(
            f"{where}: format_version: expected <= {FORMAT_VERSION}{hint}, got {version!r}"
        )


def read_episode(path: str | Path, keys: tuple[str, ...] | None = None) -> dict:
    """Load one episode file: the arrays (all, or ``keys``) plus ``"meta"`` (a dict).

    ``"agent_info"`` (a list) is included when the file has it. Raises :class:`EpisodeError`
    naming ``path`` for a missing, truncated, corrupt or foreign file.
    """
    path = Path(path)
    keys = ARRAY_KEYS if keys is None else tuple(keys)
    bad = [k for k in keys if k not in _SPEC]
    check(not bad, "keys", f"a subset of {ARRAY_KEYS}", bad)
    where = str(path)
    if not path.is_file():
        raise EpisodeError(f"{where}: episode file does not exist")
    if not zipfile.is_zipfile(path):
        raise EpisodeError(
            f"{where}: not a {FORMAT_NAME} file (not a zip/.npz archive, or "
            f"truncated: no zip directory at its end)"
        )
    try:
        with np.load(path, allow_pickle=False) as npz:
            names = set(npz.files)
            if "meta" not in names:
                raise EpisodeError(
                    f"{where}: not a {FORMAT_NAME} file (no 'meta' entry; "
                    f"entries: {sorted(names)[:8]})"
                )
            meta = json.loads(str(npz["meta"][()]))
            _check_format(meta, where, "file", " (upgrade leapbot-lite?)")
            missing = [k for k in META_KEYS if k not in meta]
            if missing:
                raise EpisodeError(f"{where}: meta is missing keys {missing}")
            missing = [k for k in keys if k not in names]
            if missing:
                raise EpisodeError(f"{where}: missing arrays {missing}")
            out: dict[str, Any] = {k: npz[k] for k in keys}
            if "agent_info" in names:
                out["agent_info"] = json.loads(str(npz["agent_info"][()]))
    except EpisodeError:
        raise
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError) as e:
        # BadZipFile: truncated (no central directory) or bad CRC; ValueError: a bad .npy
        # header, bad JSON, or a non-zip file numpy tried to unpickle.
        raise EpisodeError(
            f"{where}: truncated or corrupt episode file ({type(e).__name__}: {e})"
        ) from e
    except Exception as e:  # zlib.error and friends
        raise EpisodeError(f"{where}: unreadable episode file ({type(e).__name__}: {e})") from e
    _validate({k: out[k] for k in keys}, meta, where)
    out["meta"] = meta
    return out


# ----------------------------------------------------------------------------- manifest


def new_manifest(generator: dict, model_signature: str) -> dict:
    return {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "generator": generator,
        "model_signature": model_signature,
        "episodes": [],
    }


def read_manifest(directory: str | Path) -> dict:
    """Load and check ``DIR/manifest.json`` (:class:`EpisodeError` naming it when bad)."""
    path = Path(directory) / MANIFEST
    if not path.is_file():
        raise EpisodeError(
            f"{path}: no manifest (not an episode directory, or no episode "
            f"was ever completed there)"
        )
    try:
        manifest = json.loads(path.read_text())
    except (OSError, ValueError, RecursionError) as e:  # ValueError: bad JSON, UTF-8 or number
        raise EpisodeError(f"{path}: corrupt manifest ({type(e).__name__}: {e})") from e
    _check_format(manifest, str(path), "manifest")
    if not isinstance(manifest.get("episodes"), list):
        raise EpisodeError(
            f"{path}: 'episodes': expected a list, got {type(manifest.get('episodes')).__name__}"
        )
    if not isinstance(manifest.get("generator", {}), dict):
        raise EpisodeError(
            f"{path}: 'generator': expected an object, got {manifest['generator']!r:.80}"
        )
    seen: set[int] = set()
    for k, entry in enumerate(manifest["episodes"]):
        _check_entry(entry, f"{path}: episodes[{k}]", seen)
    return manifest


# manifest entry key -> (what it must be, test); ``file`` must also be episode_filename(index)
_ENTRY_SPEC: dict[str, tuple[str, Callable[[Any], bool]]] = {
    "index": ("an int >= 0", lambda v: type(v) is int and v >= 0),
    "file": ("a str", lambda v: isinstance(v, str)),
    "seed": ("an int", lambda v: type(v) is int),
    "steps": ("an int >= 1", lambda v: type(v) is int and v >= 1),
    "success": ("a bool", lambda v: isinstance(v, bool)),
    "failure_reason": ("a str or null", lambda v: v is None or isinstance(v, str)),
    "instruction": ("a str", lambda v: isinstance(v, str)),
    "bytes": ("an int >= 0", lambda v: type(v) is int and v >= 0),
    "sha256": ("a str", lambda v: isinstance(v, str)),
}


def _check_entry(entry: Any, where: str, seen: set[int]) -> None:
    """One manifest entry; ``file == episode_filename(index)``: never outside its directory."""
    if not isinstance(entry, dict):
        raise EpisodeError(f"{where}: expected an object, got {type(entry).__name__}")
    missing = [key for key in _ENTRY_SPEC if key not in entry]
    if missing:
        raise EpisodeError(f"{where}: missing keys {missing}")
    for key, (expected, ok) in _ENTRY_SPEC.items():
        if not ok(entry[key]):
            raise EpisodeError(f"{where}: {key}: expected {expected}, got {entry[key]!r}")
    index = entry["index"]
    if index in seen:
        raise EpisodeError(f"{where}: index: expected unique indices, got {index} again")
    seen.add(index)
    if entry["file"] != episode_filename(index):
        raise EpisodeError(
            f"{where}: file: expected {episode_filename(index)!r} (index {index}), "
            f"got {entry['file']!r}"
        )


def write_manifest(directory: str | Path, manifest: dict) -> None:
    eps = sorted(manifest["episodes"], key=lambda e: e["index"])
    manifest = {**manifest, "episodes": eps, "num_episodes": len(eps),
                "num_success": sum(bool(e["success"]) for e in eps),
                "steps": sum(int(e["steps"]) for e in eps)}
    atomic_write_json(Path(directory) / MANIFEST, json.loads(dumps(manifest)))


class EpisodeDir:
    """A demonstration directory: ``len(d)``, ``d.episode(i)``, ``d.manifest``, ``d.entries``.

    Episodes are numbered ``0..len(d)-1`` in manifest order (= generation index).
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if not self.path.is_dir():
            raise EpisodeError(f"{self.path}: episode directory does not exist")
        self.manifest = read_manifest(self.path)
        self.entries: list[dict] = sorted(self.manifest["episodes"], key=lambda e: e["index"])

    def __len__(self) -> int:
        return len(self.entries)

    def __repr__(self) -> str:
        n_ok = len(self.successful())
        return f"EpisodeDir({str(self.path)!r}, episodes={len(self)}, success={n_ok})"

    def _entry(self, i: int) -> dict:
        if not (isinstance(i, (int, np.integer)) and 0 <= i < len(self)):
            raise ConfigError(f"episode: expected an index in [0, {len(self)}), got {i!r}")
        return self.entries[int(i)]

    def file(self, i: int) -> Path:
        return self.path / self._entry(i)["file"]

    def meta(self, i: int) -> dict:
        """The manifest entry of episode ``i`` (seed, steps, success, ...) without loading it."""
        return dict(self._entry(i))

    def episode(self, i: int, keys: tuple[str, ...] | None = None) -> dict:
        """Load episode ``i`` (see :func:`read_episode`)."""
        path = self.file(i)
        ep = read_episode(path, keys)
        sig, got = self.manifest.get("model_signature"), ep["meta"].get("model_signature")
        if sig and got != sig:
            raise EpisodeError(
                f"{path}: model_signature {got!r} differs from the manifest's {sig!r}"
            )
        return ep

    def lengths(self) -> list[int]:
        return [int(e["steps"]) for e in self.entries]

    def successful(self) -> list[int]:
        """Indices of episodes whose ``success`` is true."""
        return [i for i, e in enumerate(self.entries) if e["success"]]
