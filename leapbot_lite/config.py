"""Scale switch, seeding, paths, config validation and overrides shared by every module.

``get_scale()`` reads ``LEAPBOT_SCALE`` (every config has a ``preset(scale)``);
``apply_overrides`` is the one override function; ``seed_everything`` the one seeding
function; ``repo_root()`` / ``artifacts_root()`` resolve from the package location.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import random
from pathlib import Path
from typing import Any

# a headless GL backend before mujoco is imported anywhere, unless the user chose one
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
    import torch

    np.random.seed(seed % 2**32)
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


# --------------------------------------------------------------------------- overrides
# One override syntax for every verb and ``ensure(overrides=...)``: dotted field paths, values
# as Python objects or command-line text.

_WORDS = {"none": None, "null": None, "true": True, "false": False}


def _parse_text(text: str) -> Any:
    """Command-line text as JSON, or ``none`` / ``true`` / ``false``, else the text itself."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return _WORDS.get(text.strip().lower(), text)


def parse_assignments(items, what: str = "--set", form: str = "FIELD=VALUE") -> dict[str, str]:
    """``["train.lr=3e-4", "mot.depth=6"]`` -> ``{"train.lr": "3e-4", "mot.depth": "6"}``
    (``what`` and ``form`` name the option in an error)."""
    out: dict[str, str] = {}
    for item in items:
        check(isinstance(item, str) and "=" in item, what, form, item)
        key, text = item.split("=", 1)
        key = key.strip()
        check(bool(key), what, f"{form} with a name", item)
        check(key not in out, f"{what} {key}", "given once", f"again as {item!r}")
        out[key] = text.strip()
    return out


def _describe(hint: Any) -> str:
    return getattr(hint, "__name__", None) or str(hint).replace("typing.", "")


def _coerce(value: Any, hint: Any, current: Any, field: str) -> Any:
    """``value`` as a value of type ``hint`` (the field's annotation; ``current`` when there is
    none). Text is parsed as JSON, or ``none``/``true``/``false``, else kept as a string."""
    import types
    import typing

    if hint is None or hint is Any:
        hint = type(current) if current is not None else Any
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if type(None) in args and (
            value is None or (isinstance(value, str) and value.strip().lower() in ("none", "null"))
        ):
            return None
        for arm in (a for a in args if a is not type(None)):
            try:
                return _coerce(value, arm, current, field)
            except ConfigError:
                continue
        raise ConfigError(f"{field}: expected {_describe(hint)}, got {value!r}")
    raw = value  # what an error message shows: the text as given
    if isinstance(value, str) and hint is not str and hint is not Any:
        value = _parse_text(value.strip())
    if hint is Any:
        return value
    if dataclasses.is_dataclass(hint):
        check(dataclasses.is_dataclass(value) or isinstance(value, dict), field,
              f"a {hint.__name__} (set its fields as {field}.NAME)", raw)
        return value if dataclasses.is_dataclass(value) else config_from_dict(hint, value, field)
    kind = origin or hint
    if kind is bool:
        check(isinstance(value, bool), field, "true or false", raw)
    elif kind is int:
        check(isinstance(value, int) and not isinstance(value, bool), field, "an int", raw)
    elif kind is float:
        check(isinstance(value, (int, float)) and not isinstance(value, bool), field, "a number",
              raw)
        value = float(value)
    elif kind is str:
        check(isinstance(value, str), field, "a string", raw)
    elif kind in (tuple, list):
        check(isinstance(value, (list, tuple)), field, "a list, e.g. [1,2]", raw)
        if kind is tuple and args and args[-1] is not Ellipsis:
            check(len(value) == len(args), field, f"{len(args)} values", value)
            value = tuple(_coerce(v, a, None, field) for v, a in zip(value, args))
        else:
            item = args[0] if args else Any
            value = kind(_coerce(v, item, None, field) for v in value)
    elif kind is dict:
        check(isinstance(value, dict), field, "a JSON object, e.g. {\"a\": 1}", raw)
    return value


def _hints(cls) -> dict:
    import typing

    try:
        return typing.get_type_hints(cls)
    except Exception:  # an annotation that does not resolve: fall back to current values
        return {}


def config_from_dict(cls, data: dict, where: str = "") -> Any:
    """A ``cls`` dataclass from a (nested) dict such as a stored record or a preset table;
    nested dataclass fields are built from their dicts, values coerced to the annotations."""
    check(isinstance(data, dict), where or cls.__name__, f"a dict of {cls.__name__} fields",
          type(data).__name__)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - set(fields))
    check(not unknown, where or cls.__name__, f"fields of {cls.__name__} {sorted(fields)}",
          unknown)
    hints = _hints(cls)
    kw = {k: v if v is None else _coerce(v, hints.get(k), None, f"{where}{k}")
          for k, v in data.items()}
    return cls(**kw)


def apply_overrides(cfg: Any, overrides: dict[str, Any] | None, where: str = "") -> Any:
    """A copy of dataclass ``cfg`` with ``overrides`` (dotted path -> value or text) applied.

    ``apply_overrides(cfg, {"train.lr": "3e-4", "mot.depth": 6})``; a path may end inside a dict
    field. Text is coerced to the field's annotation, a value checked against it. Dataclasses on
    a changed path are rebuilt with ``dataclasses.replace`` (``__post_init__`` runs again). An
    unknown name raises :class:`ConfigError` naming the field (after ``where``) and the valid ones.
    """
    if not overrides:
        return cfg
    check(dataclasses.is_dataclass(cfg), where.rstrip(".") or "config",
          "a dataclass config to override", type(cfg).__name__)
    grouped: dict[str, dict[str, Any]] = {}
    direct: dict[str, Any] = {}
    names = {f.name for f in dataclasses.fields(cfg) if f.init}
    hints = _hints(type(cfg))
    for key, value in overrides.items():
        head, _, rest = str(key).partition(".")
        check(head in names, f"{where}{key}", f"a field of {type(cfg).__name__} {sorted(names)}",
              head)
        if rest:
            grouped.setdefault(head, {})[rest] = value
        else:
            direct[head] = _coerce(value, hints.get(head), getattr(cfg, head), f"{where}{head}")
    for head, sub in grouped.items():
        current = direct.get(head, getattr(cfg, head))
        if isinstance(current, dict):
            new = dict(current)
            for k, v in sub.items():
                check("." not in k, f"{where}{head}.{k}", "one key inside a dict field", k)
                new[k] = _parse_text(v) if isinstance(v, str) else v
            direct[head] = new
        else:
            check(dataclasses.is_dataclass(current), f"{where}{head}.{next(iter(sub))}",
                  f"a field of a nested config ({head} is a {type(current).__name__})", head)
            direct[head] = apply_overrides(current, sub, f"{where}{head}.")
    return dataclasses.replace(cfg, **direct)
