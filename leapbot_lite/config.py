"""Scale switch, seeding, paths and config validation shared by every module.

* ``get_scale()`` reads ``LEAPBOT_SCALE`` (``toy`` by default); every config dataclass has a
  ``preset(scale)`` classmethod so the same code path runs all three scales.
* ``seed_everything(seed)`` is the one seeding function of the project.
* ``repo_root()`` / ``artifacts_root()`` resolve from the package location, never from the
  working directory (nbmake runs notebooks inside ``notebooks/``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import random
from pathlib import Path
from typing import Any

# The library picks a headless GL backend before mujoco is imported anywhere, and never
# overrides a value the user chose (see environment.md).
os.environ.setdefault("MUJOCO_GL", "egl")
if os.environ["MUJOCO_GL"] in ("egl", "osmesa"):
    os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

SCALES = ("toy", "small", "paper")
SCALE_ENV = "LEAPBOT_SCALE"
ARTIFACTS_ENV = "LEAPBOT_ARTIFACTS"


class ConfigError(ValueError):
    """A bad value in a config or an input; the message names field, expected and actual."""


def check(ok: bool, field: str, expected: str, actual: Any) -> None:
    """Raise :class:`ConfigError` naming ``field`` unless ``ok``."""
    if not ok:
        raise ConfigError(f"{field}: expected {expected}, got {actual!r}")


def get_scale(scale: str | None = None) -> str:
    """The active scale: ``scale`` if given, else ``$LEAPBOT_SCALE``, else ``"toy"``."""
    value = scale if scale is not None else os.environ.get(SCALE_ENV, "toy")
    check(value in SCALES, SCALE_ENV if scale is None else "scale", f"one of {SCALES}", value)
    return value


def seed_everything(seed: int) -> None:
    """Seed Python, NumPy and torch (CPU and CUDA) for a reproducible run."""
    check(isinstance(seed, int) and seed >= 0, "seed", "a non-negative int", seed)
    random.seed(seed)
    import numpy as np

    np.random.seed(seed % 2**32)
    try:
        import torch
    except ImportError:  # pragma: no cover - torch is a hard dependency
        return
    torch.manual_seed(seed)
    if torch.cuda.is_available():
        torch.cuda.manual_seed_all(seed)


def repo_root() -> Path:
    """The checkout this package lives in (or the package's parent when installed)."""
    return Path(__file__).resolve().parent.parent


def artifacts_root() -> Path:
    """Where cached pipeline artifacts live: ``$LEAPBOT_ARTIFACTS`` or ``<repo>/artifacts``."""
    env = os.environ.get(ARTIFACTS_ENV)
    root = Path(env).expanduser().resolve() if env else repo_root() / "artifacts"
    root.mkdir(parents=True, exist_ok=True)
    return root


def config_to_dict(cfg: Any) -> dict:
    """A JSON-able dict of a (possibly nested) dataclass config, every field included."""
    if dataclasses.is_dataclass(cfg):
        return {f.name: config_to_dict(getattr(cfg, f.name)) for f in dataclasses.fields(cfg)}
    if isinstance(cfg, (list, tuple)):
        return [config_to_dict(v) for v in cfg]
    if isinstance(cfg, dict):
        return {str(k): config_to_dict(v) for k, v in cfg.items()}
    return cfg


def config_hash(cfg: Any, length: int = 12) -> str:
    """A stable short hash of a config (dataclass or dict), used to key cached artifacts."""
    blob = json.dumps(config_to_dict(cfg), sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:length]


def diff_configs(expected: dict, actual: dict, prefix: str = "") -> list[str]:
    """Field-by-field differences between two config dicts, as ``"field: a != b"`` lines."""
    out = []
    for key in sorted(set(expected) | set(actual)):
        name = f"{prefix}{key}"
        a, b = expected.get(key, "<missing>"), actual.get(key, "<missing>")
        if isinstance(a, dict) and isinstance(b, dict):
            out += diff_configs(a, b, prefix=name + ".")
        elif a != b:
            out.append(f"{name}: {a!r} != {b!r}")
    return out

# Demonstrations use episode seeds [0, EVAL_SEED_OFFSET); closed-loop evaluation seeds start
# here, so evaluation never replays a training scene.
EVAL_SEED_OFFSET = 1_000_000
