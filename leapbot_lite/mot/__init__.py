"""The asymmetric Mixture-of-Transformers (Anchor DiT + Action DiT) with flow matching.

Public API (docs/CONTRACTS.md, "mot"):

    cfg = MoTConfig.preset(scale)
    model = WorldActionMoT(cfg)
    out = model(z_obs, z_fut_t, a_t, t_z, t_a, context)   # dict(v_s, v_a, z_future_hat, h_a)
    cache = build_semantic_cache(model, z_obs, context)
    actions = sample_actions(model, z_obs, context, steps=cfg.euler_steps, generator=g)

Modules: ``rope`` (3D/1D RoPE), ``masks`` (mask variants), ``blocks`` (per-stream layers,
joint masked attention), ``model`` (tokens, forward, parameter counts), ``flow`` (flow
matching, shift, loss, Euler), ``cache`` (static semantic cache, cached and joint sampling),
``text`` (offline text encoder, T5), ``bench`` (``leapbot bench inference``).
"""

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
