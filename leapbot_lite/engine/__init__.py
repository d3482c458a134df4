"""Training engine: one Trainer for every stage, exact resume, torchrun DDP, cached stages
(:mod:`.pipeline`). Names are imported lazily: ``engine.pipeline`` imports no torch."""

_LAZY = {"TrainConfig": "leapbot_lite.engine.trainer", "Trainer": "leapbot_lite.engine.trainer"}
__all__ = list(_LAZY)


def __getattr__(name):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'leapbot_lite.engine' has no attribute {name!r}")
