"""Atomic, verifiable training checkpoints and final-weight files.

A checkpoint ``checkpoints/step_00000100/`` holds ``model.safetensors``, ``ema.safetensors``
(with ``ema_decay``), ``state.pt`` (optimiser, schedule, sampler, per-rank RNG states, config
record; plain containers loadable with ``weights_only=True``) and ``meta.json`` (the SHA-256 of
each, written last). It is assembled under a hidden ``.step_*.tmp`` name, fsync'd and renamed
into place, so readers see a whole checkpoint or none; loading verifies the checksums. Final
weights are checked against the digests in their stage's ``done.json``. Headers are canonical
(metadata keys sorted), so identical tensors give identical bytes.
"""

from __future__ import annotations

import json
import logging
import os
import re
import shutil
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import save as safetensors_bytes
from torch import nn

from leapbot_lite.config import ConfigError
from leapbot_lite.io import atomic_path, file_sha256, fsync, read_json

log = logging.getLogger(__name__)

FORMAT = "leapbot-lite-checkpoint"
DONE_RECORD = "done.json"  # a finished stage's record; its "sha256" maps file name -> digest
VERSION = 1
WEIGHTS_FORMAT = "leapbot-lite-weights"
_STEP_DIR = re.compile(r"^step_(\d{8})$")


class CheckpointError(ConfigError):
    """A checkpoint or weights file that is unreadable, corrupt, foreign or mismatched."""


# --------------------------------------------------------------------------- tensors files


def _split_state(state: dict[str, Any]) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    tensors = {k: v for k, v in state.items() if isinstance(v, torch.Tensor)}
    extra = {k: v for k, v in state.items() if not isinstance(v, torch.Tensor)}
    return tensors, extra


def save_tensors(path: Path, tensors: dict[str, torch.Tensor], kind: str, **meta: str) -> None:
    """Write ``tensors`` as safetensors at ``path`` (not atomic by itself; callers rename).

    Tensors sharing storage (tied weights) are stored once, the others listed as aliases
    (safetensors' own ``save_model`` takes a module, not a dict).
    """
    first: dict[tuple, str] = {}  # (device, address, shape, stride, dtype) -> first name
    data: dict[str, torch.Tensor] = {}
    aliases: dict[str, str] = {}
    for k, v in tensors.items():
        key = (v.device, v.data_ptr(), tuple(v.shape), v.stride(), v.dtype)
        if v.numel() and key in first:
            aliases[k] = first[key]
        else:
            first[key] = k
            data[k] = v.detach().to("cpu").contiguous()
    metadata = {"format": kind, "version": str(VERSION), "aliases": json.dumps(aliases), **meta}
    Path(path).write_bytes(canonical_safetensors(safetensors_bytes(data, metadata=metadata)))


def canonical_safetensors(blob: bytes) -> bytes:
    """``blob`` (a safetensors file) with its metadata keys sorted in the JSON header (the
    library writes them from a hash map, in an order that changes between processes)."""
    n = int.from_bytes(blob[:8], "little")
    header = json.loads(blob[8 : 8 + n])
    if "__metadata__" in header:
        header["__metadata__"] = dict(sorted(header["__metadata__"].items()))
    text = json.dumps(header, separators=(",", ":"), ensure_ascii=False).encode()
    text += b" " * (-len(text) % 8)  # the data starts 8-byte aligned, as the library writes it
    return len(text).to_bytes(8, "little") + text + blob[8 + n :]


def verify_recorded_digest(path: str | os.PathLike) -> None:
    """Raise :class:`CheckpointError` if ``done.json`` beside ``path`` records another SHA-256
    (a file the record does not list, or no record, passes)."""
    path = Path(path)
    record = path.parent / DONE_RECORD
    if not record.is_file():
        return
    try:
        digests = json.loads(record.read_text()).get("sha256") or {}
    except (json.JSONDecodeError, UnicodeDecodeError, AttributeError) as e:
        raise CheckpointError(f"{record}: not a valid stage record ({e})") from e
    want = digests.get(path.name) if isinstance(digests, dict) else None
    if want is not None and file_sha256(path) != want:
        raise CheckpointError(
            f"{path}: sha256 does not match the one recorded in {record} "
            "(corrupt or modified file; rebuild the stage)"
        )


def load_tensors(path: Path, *kinds: str,
                 verify: bool = True) -> tuple[dict[str, torch.Tensor], dict]:
    """Read a file written by :func:`save_tensors` with one of the format tags ``kinds`` (any
    if none; ``verify``: against its ``done.json`` digest); ``CheckpointError`` names the file."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such weights file")
    if verify:
        verify_recorded_digest(path)
    try:
        with safe_open(str(path), framework="pt") as f:
            metadata = f.metadata() or {}
            tensors = {k: f.get_tensor(k) for k in f.keys()}
    except (SafetensorError, OSError, ValueError, RuntimeError) as e:
        raise CheckpointError(f"{path}: not a readable safetensors file ({e})") from e
    if kinds and metadata.get("format") not in kinds:
        raise CheckpointError(
            f"{path}: format: expected {kinds[0]!r}, got {metadata.get('format')!r} "
            "(a file not written by leapbot-lite?)"
        )
    for alias, target in json.loads(metadata.get("aliases", "{}")).items():
        tensors[alias] = tensors[target]
    return tensors, metadata


def _load_into(model: nn.Module, tensors: dict[str, torch.Tensor], extra: dict, path: Path) -> None:
    expected = model.state_dict()
    missing = sorted(set(expected) - set(tensors) - set(extra))
    unexpected = sorted((set(tensors) | set(extra)) - set(expected))
    if missing or unexpected:
        raise CheckpointError(
            f"{path}: does not match the model: missing keys {missing[:8]}, "
            f"unexpected keys {unexpected[:8]}"
        )
    for k in expected:  # model order: the first mismatching parameter is reported
        if k in tensors and tuple(expected[k].shape) != tuple(tensors[k].shape):
            raise CheckpointError(
                f"{path}: {k}: expected shape {tuple(expected[k].shape)}, "
                f"got {tuple(tensors[k].shape)}"
            )
    model.load_state_dict({**tensors, **extra}, strict=True)  # copied onto the model's device


def save_weights(path: str | os.PathLike, tensors: dict[str, torch.Tensor], **meta: str) -> None:
    """Atomically write ``tensors`` to ``path`` as a final-weights file."""
    with atomic_path(path) as tmp:
        save_tensors(tmp, tensors, WEIGHTS_FORMAT, **meta)


def save_model_weights(model: nn.Module, path: str | os.PathLike, **meta: str) -> Path:
    """Atomically write ``model``'s tensors to ``path`` (safetensors)."""
    tensors, extra = _split_state(model.state_dict())
    if extra:
        log.warning("%s: non-tensor model state %s is not stored in final weights", path,
                    list(extra))
    save_weights(path, tensors, **meta)
    return Path(path)


def load_model_weights(model: nn.Module, path: str | os.PathLike) -> nn.Module:
    """Load final weights into ``model`` (strict) from a ``.safetensors`` file or a directory
    holding ``model.safetensors`` (an artifact or a checkpoint); errors name keys or shapes."""
    path = Path(path)
    if path.is_dir():
        path = path / "model.safetensors"
    _load_into(model, load_tensors(path, WEIGHTS_FORMAT, FORMAT)[0], {}, path)
    return model


# --------------------------------------------------------------------------- checkpoints


def list_checkpoints(root: str | os.PathLike) -> list[Path]:
    """Complete checkpoint directories under ``root``, oldest first (temporaries never listed)."""
    root = Path(root)
    if not root.is_dir():
        return []
    # the step is zero-padded to 8 digits: name order is step order
    return sorted(p for p in root.iterdir() if p.is_dir() and _STEP_DIR.match(p.name))


def latest_checkpoint(root: str | os.PathLike) -> Path | None:
    ckpts = list_checkpoints(root)
    return ckpts[-1] if ckpts else None


def remove_temporaries(root: str | os.PathLike) -> list[Path]:
    """Delete half-written checkpoint directories left by a killed run; returns them."""
    root = Path(root)
    stale = list(root.glob(".step_*.tmp")) if root.is_dir() else []
    for p in stale:
        log.warning("removing incomplete checkpoint %s (interrupted save)", p)
        shutil.rmtree(p, ignore_errors=True)
    return stale


def save_checkpoint(root: str | os.PathLike, step: int, model_state: dict, state: dict,
                    ema_state: dict | None = None, keep_last: int = 2) -> Path:
    """Write checkpoint ``step`` under ``root`` atomically; keep the newest ``keep_last``.
    ``state``: plain containers, numbers, strings and tensors only (``weights_only=True``)."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    final = root / f"step_{step:08d}"
    tmp = root / f".{final.name}.{os.getpid()}.tmp"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    tensors, extra = _split_state(model_state)
    save_tensors(tmp / "model.safetensors", tensors, FORMAT, step=str(step))
    if ema_state is not None:
        save_tensors(tmp / "ema.safetensors", ema_state, FORMAT, step=str(step))
    payload = {"format": FORMAT, "version": VERSION, "step": step, "model_extra": extra, **state}
    torch.save(payload, tmp / "state.pt")
    digests = {}
    for f in sorted(tmp.iterdir()):
        fsync(f)
        digests[f.name] = file_sha256(f)
    meta = {"format": FORMAT, "version": VERSION, "step": step, "sha256": digests}
    (tmp / "meta.json").write_text(json.dumps(meta, indent=1, sort_keys=True) + "\n")
    fsync(tmp / "meta.json")
    fsync(tmp)
    old = root / f".{final.name}.{os.getpid()}.old.tmp"
    if final.exists():  # re-saving a step (e.g. after a resume at that step): swap out the old one
        os.rename(final, old)
    os.rename(tmp, final)
    shutil.rmtree(old, ignore_errors=True)
    fsync(root)
    for stale in list_checkpoints(root)[:-keep_last] if keep_last > 0 else []:
        shutil.rmtree(stale, ignore_errors=True)
    return final


def load_checkpoint(path: str | os.PathLike) -> dict:
    """Verify and read a checkpoint directory: ``dict(step, model_tensors, model_extra, ema
    (or None), state, path)``; :class:`CheckpointError` names a missing, corrupt or foreign file."""
    path = Path(path)
    meta_path = path / "meta.json"
    meta = read_json(meta_path, "a leapbot-lite checkpoint's meta.json", CheckpointError)
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise CheckpointError(
            f"{meta_path}: format: expected {FORMAT!r}, got "
            f"{meta.get('format') if isinstance(meta, dict) else meta!r}"
        )
    if meta.get("version") != VERSION:
        raise CheckpointError(f"{meta_path}: version: expected {VERSION}, "
                              f"got {meta.get('version')!r}")
    for name, digest in meta.get("sha256", {}).items():
        f = path / name
        if not f.is_file():
            raise CheckpointError(f"{f}: missing from checkpoint")
        if file_sha256(f) != digest:
            raise CheckpointError(f"{f}: checksum mismatch (corrupt or modified file)")
    tensors = load_tensors(path / "model.safetensors", FORMAT, verify=False)[0]  # checked above
    ema_path = path / "ema.safetensors"
    ema = load_tensors(ema_path, FORMAT, verify=False)[0] if ema_path.exists() else None
    state_path = path / "state.pt"
    try:
        state = torch.load(state_path, map_location="cpu", weights_only=True)
    except Exception as e:  # unpickling errors come in many types
        raise CheckpointError(f"{state_path}: not loadable with weights_only=True ({e})") from e
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise CheckpointError(f"{state_path}: not a leapbot-lite training state")
    return {"step": int(state["step"]), "model_tensors": tensors,
            "model_extra": state.pop("model_extra", {}), "ema": ema, "state": state, "path": path}


def restore_model(model: nn.Module, ckpt: dict) -> None:
    path = ckpt["path"] / "model.safetensors"
    _load_into(model, ckpt["model_tensors"], ckpt["model_extra"], path)
