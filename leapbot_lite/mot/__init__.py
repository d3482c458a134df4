"""The asymmetric Mixture-of-Transformers (Anchor DiT + Action DiT) with flow matching
(docs/CONTRACTS.md, "mot")."""

from leapbot_lite.mot.cache import (  # noqa: F401
    SemanticCache,
    action_velocity,
    build_semantic_cache,
    sample_actions,
    sample_joint,
)
from leapbot_lite.mot.config import MoTConfig  # noqa: F401
from leapbot_lite.mot.flow import FlowScheduler, shift_time, world_action_loss  # noqa: F401
from leapbot_lite.mot.masks import MASK_VARIANTS, build_mask, draw_mask  # noqa: F401
from leapbot_lite.mot.model import WorldActionMoT, count_parameters  # noqa: F401
from leapbot_lite.mot.text import OfflineTextEncoder, T5TextEncoder  # noqa: F401
