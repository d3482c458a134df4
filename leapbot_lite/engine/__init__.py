"""Training engine: one Trainer for every stage, exact resume, torchrun DDP, cached stages.

``TrainConfig`` / ``Trainer`` / ``TrainResult`` (:mod:`.trainer`), checkpoints and
``load_model_weights`` (:mod:`.checkpoint`), data parallelism (:mod:`.distributed`), the stage
registry and ``ensure`` (:mod:`.pipeline`). Names are imported lazily so that
``leapbot_lite.engine.pipeline`` stays light (no torch import).
"""

_LAZY = {
    "TrainConfig": "leapbot_lite.engine.trainer",
    "Trainer": "leapbot_lite.engine.trainer",
    "TrainResult": "leapbot_lite.engine.trainer",
    "CheckpointError": "leapbot_lite.engine.checkpoint",
    "load_model_weights": "leapbot_lite.engine.checkpoint",
    "save_model_weights": "leapbot_lite.engine.checkpoint",
}
__all__ = list(_LAZY)


def __getattr__(name):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'leapbot_lite.engine' has no attribute {name!r}")
