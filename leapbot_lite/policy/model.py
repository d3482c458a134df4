"""The world-action model of Stage III: the asymmetric MoT + normalisers + flow-matching loss.

Training objective (paper Sec. "Asymmetric Latent Dynamics Distillation" and appendix
"Flow-Matching Objectives" / "Future Semantic Head"):

    z^t = (1 - t_z) z_fut + t_z eps_z,      a^t = (1 - t_a) a + t_a eps_a,   eps ~ N(0, I)
    L_action   = || u^a(a^t, z^t, c, t) - (eps_a - a) ||^2        (valid, un-padded steps only)
    L_semantic = || u^s(z^t, c, t)     - (eps_z - z_fut) ||^2
    L_future   = SmoothL1( LN(z_future_hat), LN(z_fut) )
    L_train    = lambda_a L_action + lambda_s L_semantic + lambda_f L_future

with ``a`` the normalised action chunk, ``z_fut`` the ISAE latents of the frames k steps ahead,
``c`` the context (instruction tokens + proprioception). The two timesteps are drawn from
independent schedulers, each ``t = s u / (1 + (s - 1) u)``, ``u ~ U(0, 1)``, shift ``s = 5``
(appendix "Training Objectives and Optimization").

Loss weights: the paper's training table gives ``lambda_a = lambda_s = 1, lambda_f = 0`` (the
paper preset); the toy/small presets use its best ablation row, ``lambda_f = 0.2``.
``use_semantic=False`` is the ablation baseline "without semantic context" (first ablation row).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import torch
from torch import nn

from leapbot_lite.config import apply_overrides, check, get_scale
from leapbot_lite.engine.train_config import TrainConfig
from leapbot_lite.mot import (MoTConfig, WorldActionMoT, build_semantic_cache, sample_actions,
                              sample_joint, world_action_loss)
from leapbot_lite.mot.masks import MaskVariant, build_mask
from leapbot_lite.policy.encode import embed_instructions
from leapbot_lite.policy.normalize import (Normalizer, Normalizers, from_model_actions,
                                           to_model_actions)
from leapbot_lite.policy.objects import ObjectHead, object_loss, object_loss_at_t1
from leapbot_lite.policy.raw_visual import RawVisualEmbed

ACTION_REPRS = ("absolute", "delta")


# Not in the paper, for the toy and small presets: the object-position loss, step-0 windows drawn
# 80x as often, proprio dropout, independent timesteps for the two streams, lambda_f = 0.2.
NOT_IN_PAPER = dict(lambda_obj=1.0, early_steps=1, early_repeat=80, proprio_dropout=0.5,
                    independent_t=True, lambda_f=0.2)

# Not in the paper, for the toy and small presets: sampling from the noise's mode (temperature 0)
# and R = H (the whole chunk executed); ``leapbot eval --temperature/--execute`` override them.
NOT_IN_PAPER_SAMPLING = dict(temperature=0.0, execute_fraction=1.0)

SAMPLERS = ("cached", "joint")  # closed-loop inference (WorldActionModel.sample_normalized)


def paper_settings() -> dict:
    """The paper's value of every field in :data:`NOT_IN_PAPER` and
    :data:`NOT_IN_PAPER_SAMPLING`: the ``paper_faithful`` variant's policy overrides."""
    defaults = {f.name: f.default for f in dataclasses.fields(PolicyConfig)}
    return {k: defaults[k] for k in {**NOT_IN_PAPER, **NOT_IN_PAPER_SAMPLING}}


# The presets per scale (paper: its training table verbatim).
PRESETS = {
    "toy": dict(heldout_episodes=2, heldout_windows=64, **NOT_IN_PAPER, **NOT_IN_PAPER_SAMPLING,
                train=dict(steps=300, batch_size=32, lr=1e-3, warmup_steps=20, ckpt_every=100,
                           log_every=10)),
    "small": dict(heldout_episodes=10, heldout_windows=256, **NOT_IN_PAPER,
                  **NOT_IN_PAPER_SAMPLING,
                  train=dict(steps=6000, batch_size=32, lr=1e-3, warmup_steps=50,
                             ckpt_every=250, log_every=10)),
    "paper": dict(heldout_episodes=50, heldout_windows=1024,
                  train=dict(steps=400_000, batch_size=256, lr=1e-4, warmup_steps=5000,
                             ckpt_every=10_000, log_every=100)),
}


@dataclass
class PolicyConfig:
    """Stage III: the MoT (fitted to the latents when built, :func:`mot_config_for`), the
    optimisation (``train``), loss weights and variant switches."""

    scale: str = "toy"
    mot: MoTConfig | None = None  # None: MoTConfig.preset(scale)
    train: TrainConfig = field(default_factory=lambda: TrainConfig(**PRESETS["toy"]["train"]))
    lambda_a: float = 1.0
    lambda_s: float = 1.0
    lambda_f: float = 0.0  # the paper's training table (toy/small: 0.2, see NOT_IN_PAPER)
    use_semantic: bool = True
    # ablation (a) "without semantic context": camera frames as context tokens (policy.raw_visual)
    raw_visual: int = 0
    # Not in the paper: windows starting before step ``early_steps`` are drawn ``early_repeat``
    # times as often (keyframe up-weighting, Wen et al. 2021)
    early_steps: int = 0
    early_repeat: int = 1
    # Not in the paper: weight of the auxiliary object-position loss (policy.objects)
    lambda_obj: float = 0.0
    # Not in the paper: up to this many step-0 windows per batch also take the object loss
    # read at flow time t = 1 (policy.objects.object_loss_at_t1)
    obj_t1_windows: int = 0
    # Not in the paper: that readout uses one of this many other instructions, its target the
    # objects that instruction names in the same scene (0: the window's own instruction)
    obj_t1_alternatives: int = 0
    # Not in the paper: in training, each window's proprio is zeroed (= mean) with this probability
    proprio_dropout: float = 0.0
    # what the flow models (not in the paper): "delta" or "absolute" targets (policy.normalize)
    actions: str = "delta"
    # evaluation on held-out episodes
    heldout_episodes: int = 2  # the last N episodes of the demos are never trained on
    heldout_windows: int = 64  # windows sampled (evenly) for the held-out action MSE
    euler_steps: int | None = None  # None: the MoT preset's value
    # Sampling: the flow starts from ``temperature * eps`` (the paper: 1), and R =
    # ``execute_fraction`` * H actions of each chunk are executed (the paper gives no R)
    temperature: float = 1.0
    execute_fraction: float = 0.5
    # t_z and t_a drawn independently (the appendix's two schedulers; the main text shares one)
    independent_t: bool = False

    def __post_init__(self):
        self.scale = get_scale(self.scale)
        if self.mot is None:
            self.mot = MoTConfig.preset(self.scale)
        elif isinstance(self.mot, dict):  # a stored record (policy.json)
            self.mot = MoTConfig(**self.mot)
        check(isinstance(self.mot, MoTConfig), "mot", "a MoTConfig", type(self.mot).__name__)
        check(isinstance(self.train, TrainConfig), "train", "a TrainConfig",
              type(self.train).__name__)
        for name in ("lambda_a", "lambda_s", "lambda_f", "lambda_obj", "temperature"):
            v = getattr(self, name)
            check(isinstance(v, (int, float)) and v >= 0, name, "a number >= 0", v)
        check(isinstance(self.proprio_dropout, (int, float)) and 0 <= self.proprio_dropout < 1,
              "proprio_dropout", "a probability in [0, 1)", self.proprio_dropout)
        check(self.lambda_a > 0, "lambda_a", "> 0 (the policy must learn actions)", self.lambda_a)
        check(isinstance(self.use_semantic, bool), "use_semantic", "a bool", self.use_semantic)
        check(isinstance(self.raw_visual, int) and self.raw_visual >= 0
              and self.raw_visual % 8 == 0, "raw_visual", "0 or a multiple of 8 (pixels)",
              self.raw_visual)
        check(self.actions in ACTION_REPRS, "actions", f"one of {ACTION_REPRS}", self.actions)
        check(isinstance(self.obj_t1_windows, int) and self.obj_t1_windows >= 0
              and (self.obj_t1_windows == 0 or self.lambda_obj > 0), "obj_t1_windows",
              "an int >= 0, and 0 unless lambda_obj > 0", self.obj_t1_windows)
        check(isinstance(self.obj_t1_alternatives, int) and self.obj_t1_alternatives >= 0
              and (self.obj_t1_alternatives == 0 or self.obj_t1_windows > 0),
              "obj_t1_alternatives", "an int >= 0, and 0 unless obj_t1_windows > 0",
              self.obj_t1_alternatives)
        for name in ("heldout_episodes", "heldout_windows", "early_repeat"):
            v = getattr(self, name)
            check(isinstance(v, int) and v >= 1, name, "an int >= 1", v)
        check(isinstance(self.early_steps, int) and self.early_steps >= 0, "early_steps",
              "an int >= 0", self.early_steps)
        check(self.euler_steps is None or self.euler_steps >= 1, "euler_steps", "None or >= 1",
              self.euler_steps)
        check(isinstance(self.execute_fraction, (int, float)) and 0 < self.execute_fraction <= 1,
              "execute_fraction", "in (0, 1]", self.execute_fraction)
        check(isinstance(self.independent_t, bool), "independent_t", "a bool", self.independent_t)

    @classmethod
    def preset(cls, scale: str, **overrides) -> "PolicyConfig":
        """The preset of ``scale`` with ``overrides`` (dotted paths, ``apply_overrides``)."""
        check(scale in PRESETS, "scale", f"one of {tuple(PRESETS)}", scale)
        row = dict(PRESETS[scale])
        cfg = cls(scale=scale, train=TrainConfig(**row.pop("train")), **row)
        return apply_overrides(cfg, overrides)

    @property
    def variant(self) -> str:
        """A short name of the ablation row this config trains."""
        if not self.use_semantic:
            return "no-semantic"  # ablation row 1: no semantic context
        if self.lambda_s == 0 and self.lambda_f == 0:
            return "semantic-static"  # current-observation tokens only, no world-model loss
        return "semantic+world" if self.lambda_f == 0 else "semantic+world+future"


def mot_config_for(cfg: PolicyConfig, d_z: int, grid, n_views: int, horizon: int, text_dim: int):
    """``cfg.mot`` fitted to the latent dataset (``d_z``, ``grid``, ``n_views``), the chunk
    length of the demos (``horizon``) and the text encoder (``text_dim``)."""
    return dataclasses.replace(cfg.mot, d_z=int(d_z), grid=tuple(int(g) for g in grid),
                               n_views=int(n_views), horizon=int(horizon), text_dim=int(text_dim))


NO_SEMANTIC = MaskVariant(
    "no-semantic", ((True, False, False), (True, True, False), (False, False, True)),
    "ablation baseline: action queries attend only action keys (no semantic context)")


class NoSemanticMoT(WorldActionMoT):
    """A ``WorldActionMoT`` whose action rows of M block every semantic key (the ablation):
    the action stream reads only its own tokens and the context."""

    def mask(self, n_future: int):
        c = self.cfg
        return build_mask(NO_SEMANTIC, c.n_anchor, n_future, c.horizon)


class WorldActionModel(nn.Module):
    """``mot.WorldActionMoT`` + action/proprio normalisers + the Stage III loss and sampler.
    Batches are collated :class:`~leapbot_lite.policy.latents.LatentDataset` items."""

    def __init__(self, cfg: PolicyConfig, mot_cfg, normalizers: Normalizers | None = None,
                 text_encoder=None):
        super().__init__()
        self.cfg, self.mot_cfg = cfg, mot_cfg
        self.mot = (WorldActionMoT if cfg.use_semantic else NoSemanticMoT)(mot_cfg)
        action_dim = getattr(mot_cfg, "action_dim", 7)
        proprio_dim = getattr(mot_cfg, "proprio_dim", 7)
        norms = normalizers or Normalizers(Normalizer(action_dim), Normalizer(proprio_dim))
        self.action_norm, self.proprio_norm = norms.action, norms.proprio
        # policy.raw_visual: camera frames as context tokens (ablation a)
        self.visual = (RawVisualEmbed(cfg.raw_visual, mot_cfg.text_dim, mot_cfg.n_views)
                       if cfg.raw_visual else None)
        # policy.objects: training-only auxiliary head
        self.obj_head = ObjectHead(mot_cfg.d_model) if cfg.lambda_obj > 0 else None
        self._text_encoder = text_encoder  # not a submodule: frozen, rebuilt from its config
        self._text_cache: dict[str, tuple[torch.Tensor, torch.Tensor]] = {}

    def encode_actions(self, actions: torch.Tensor, proprio: torch.Tensor) -> torch.Tensor:
        """Raw chunk ``(b, H, 7)`` + raw ``proprio (b, 7)`` -> the normalised flow target."""
        return self.action_norm.normalize(to_model_actions(actions.float(), proprio.float(),
                                                           self.cfg.actions))

    def decode_actions(self, a_n: torch.Tensor, proprio: torch.Tensor) -> torch.Tensor:
        """Inverse of :meth:`encode_actions`: normalised ``(b, H, 7)`` -> raw joint targets."""
        return from_model_actions(self.action_norm.unnormalize(a_n), proprio.float(),
                                  self.cfg.actions)

    def batch_context(self, batch: dict) -> dict:
        """The MoT's context c = [text; proprio] of a batch (proprio normalised); with
        ``raw_visual`` the camera frames' tokens follow the text."""
        proprio = self.proprio_norm.normalize(batch["proprio"].float())
        text, mask = batch["text"].float(), batch["text_mask"].bool()
        if self.visual is not None:
            check("pixels" in batch, "batch.pixels", "camera frames when raw_visual > 0 "
                  "(LatentDataset.attach_pixels)", sorted(batch))
            vis = self.visual(batch["pixels"])
            text = torch.cat([text, vis], 1)
            mask = torch.cat([mask, torch.ones(vis.shape[:2], dtype=torch.bool,
                                               device=mask.device)], 1)
        return {"text": text, "text_mask": mask, "proprio": proprio}

    def loss(self, batch: dict, generator: torch.Generator | None = None):
        """Stage III loss (module docstring) -> ``(total, {action, semantic, future, total})``.

        Without semantic context, or with ``lambda_s = lambda_f = 0``, no future tokens enter
        the sequence and only ``action`` and ``total`` are reported."""
        c = self.cfg
        use_s = c.use_semantic and (c.lambda_s > 0 or c.lambda_f > 0)
        a = self.encode_actions(batch["actions"], batch["proprio"])  # (b, H, 7)
        aux = None
        if self.obj_head is not None:
            check("obj_xy" in batch, "batch.obj_xy", "object positions when lambda_obj > 0 "
                  "(LatentDataset.attach_objects)", sorted(batch))

            def aux(out):
                L, t = object_loss(self.obj_head, out["h_a"], batch["obj_xy"])
                return c.lambda_obj * L, t
        ctx = self.batch_context(batch)
        if self.training and c.proprio_dropout > 0:  # zero (= mean) proprio for some windows
            drop = torch.rand(a.shape[0], generator=generator) < c.proprio_dropout
            ctx["proprio"] = torch.where(drop[:, None].to(a.device), 0.0, ctx["proprio"])
        total, terms = world_action_loss(
            self.mot, batch["z_obs"].float(), batch["z_fut"].float() if use_s else None, a,
            ctx, batch["action_mask"].bool(), lambda_a=c.lambda_a,
            lambda_s=c.lambda_s if use_s else 0.0, lambda_f=c.lambda_f if use_s else 0.0,
            generator=generator, aux=aux, shared_t=not c.independent_t)
        metrics = {"action": terms["action"]}
        if use_s:
            metrics.update(semantic=terms["semantic"], future=terms["future"])
        if aux is not None:
            metrics.update(object=terms["object"], object_fruit_m=terms["object_fruit_m"])
        if aux is not None and c.obj_t1_windows > 0:  # the step-0 windows' object loss at t = 1
            first = torch.nonzero(batch["step"] == 0).flatten()[:c.obj_t1_windows]
            if len(first):
                L1, t1 = object_loss_at_t1(self, batch, ctx, first, generator)
                total = total + c.lambda_obj * L1
                metrics.update(object_t1=t1["object"], object_t1_fruit_m=t1["object_fruit_m"])
        metrics["total"] = float(total.detach())
        return total, metrics

    def embed_text(self, instructions: list[str]) -> tuple[torch.Tensor, torch.Tensor]:
        """``text (b, n, text_dim), text_mask (b, n)`` of b instructions (cached per string)."""
        check(self._text_encoder is not None, "WorldActionModel.text_encoder",
              "a text encoder (load the model with load_policy)", None)
        missing = [s for s in dict.fromkeys(instructions) if s not in self._text_cache]
        if missing:
            text, mask = embed_instructions(self._text_encoder, missing)
            for s, t, m in zip(missing, text, mask):
                self._text_cache[s] = (t, m)
        return (torch.stack([self._text_cache[s][0] for s in instructions]),
                torch.stack([self._text_cache[s][1] for s in instructions]))

    def temperature(self, temperature: float | None = None) -> float:
        """``temperature``, or the config's when None (validated)."""
        t = self.cfg.temperature if temperature is None else temperature
        check(isinstance(t, (int, float)) and t >= 0, "temperature", "a number >= 0", t)
        return float(t)

    def execute(self, execute: int | None = None) -> int:
        """R, the actions executed per chunk: ``execute``, or ``execute_fraction`` of H."""
        horizon = int(self.mot_cfg.horizon)
        r = max(1, round(self.cfg.execute_fraction * horizon)) if execute is None else execute
        check(isinstance(r, int) and 1 <= r <= horizon, "execute", f"an int in [1, H={horizon}]",
              execute)
        return int(r)

    @torch.no_grad()
    def sample_normalized(self, z_obs, context, generator=None, steps=None,
                          temperature: float | None = None,
                          sampler: str = "cached") -> torch.Tensor:
        """Euler sampling -> normalised ``(b, H, 7)``: ``"cached"`` (the static semantic cache,
        ``mot.sample_actions``; appendix *Inference*) or ``"joint"`` (``mot.sample_joint``).
        The flow starts from ``temperature * eps`` (None: the config's)."""
        check(sampler in SAMPLERS, "sampler", f"one of {SAMPLERS}", sampler)
        steps = steps or self.cfg.euler_steps or self.mot_cfg.euler_steps
        if sampler == "joint":
            return sample_joint(self.mot, z_obs, context, steps=steps, generator=generator,
                                temperature=self.temperature(temperature))[0]
        cache = build_semantic_cache(self.mot, z_obs, context)
        if not self.cfg.use_semantic:  # the cache's action rows of M must be the ablation's too
            M, _ = self.mot.mask(0)
            rows = M[self.mot_cfg.n_anchor:].to(z_obs.device)
            cache = dataclasses.replace(cache, action_mask=rows)
        return sample_actions(self.mot, z_obs, context, steps=steps, generator=generator,
                              cache=cache, temperature=self.temperature(temperature))

    @torch.no_grad()
    def predict_chunk(self, latents_obs, proprio, instruction, generator=None, steps=None,
                      temperature: float | None = None, sampler: str = "cached", pixels=None):
        """Action chunk ``(H, 7)`` or ``(b, H, 7)`` in real units from ``latents_obs (v, t, h,
        w, d_z)`` or ``(b, ...)``, raw ``proprio (7,)`` or ``(b, 7)``, ``instruction`` (str or b
        str) and, with ``raw_visual``, ``pixels (v, s, s, 3)`` or ``(b, ...)`` uint8."""
        z = torch.as_tensor(latents_obs, dtype=torch.float32)
        single = z.ndim == 5
        z = z[None] if single else z
        check(z.ndim == 6, "latents_obs", "(v, t, h, w, d_z) or (b, v, t, h, w, d_z)",
              tuple(z.shape))
        p = torch.as_tensor(proprio, dtype=torch.float32).reshape(z.shape[0], -1)
        instr = [instruction] * z.shape[0] if isinstance(instruction, str) else list(instruction)
        check(len(instr) == z.shape[0], "instruction", f"{z.shape[0]} strings", len(instr))
        text, mask = self.embed_text(instr)
        batch = {"text": text, "text_mask": mask, "proprio": p}
        if pixels is not None:
            pix = torch.as_tensor(pixels)
            batch["pixels"] = pix[None] if single else pix
        ctx = self.batch_context(batch)
        a = self.decode_actions(self.sample_normalized(z, ctx, generator, steps, temperature,
                                                       sampler), p)
        return a[0] if single else a
