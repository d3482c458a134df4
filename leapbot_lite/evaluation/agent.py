"""The closed-loop LeapBot-WA policy: observation -> JEPA -> ISAE -> static semantic cache ->
Action DiT -> action chunk, executed with a receding horizon (paper appendix "Training and
Inference", *Inference*: execute the first R of H actions, then observe again).

The agent follows the ``sim.rollout`` protocol (``reset(env, obs)``, ``act(obs)``,
``step_info()``) so the expert and the learned policy are evaluated by the same code.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from leapbot_lite.config import check
from leapbot_lite.policy.encode import clip_frames, encode_observation
from leapbot_lite.policy.raw_visual import observation_pixels


def check_steps(steps: int | None) -> int | None:
    """Euler steps per chunk: ``None`` (the policy's default) or an int >= 1 (what runs and
    is recorded in ``settings()``)."""
    ok = steps is None or (isinstance(steps, int) and not isinstance(steps, bool) and steps >= 1)
    check(ok, "euler_steps", "None or an int >= 1", steps)
    return steps


class WorldActionAgent:
    """A trained ``policy`` artifact (its JEPA and ISAE found from its recorded latent sources)
    for closed-loop control.

    ``execute``: R, actions executed per chunk (``None``: the policy config's
    ``execute_fraction`` of H). ``steps``: Euler steps per chunk (``None``: the policy's
    default). ``seed`` seeds the sampler's noise (re-seeded at every reset). ``temperature``:
    the flow starts from ``temperature * eps`` (``None``: the policy preset's). ``sampler``:
    ``"cached"`` (the static semantic cache) or ``"joint"`` (both streams denoised at every
    Euler step), see ``WorldActionModel.sample_normalized``.
    """

    needs_images = True

    def __init__(self, policy_dir: str | Path, execute: int | None = None,
                 steps: int | None = None, seed: int = 0, temperature: float | None = None,
                 sampler: str = "cached"):
        from leapbot_lite.isae import load_isae
        from leapbot_lite.jepa import load_feature_extractor
        from leapbot_lite.policy.stages import load_policy, policy_source

        model = load_policy(policy_dir)
        rec = model.record
        self._setup(model, load_feature_extractor(policy_source(policy_dir, rec, "encoder")),
                    load_isae(policy_source(policy_dir, rec, "isae")), execute, steps, seed,
                    temperature, None, sampler)

    @classmethod
    def from_model(cls, model, fx, isae, execute: int | None = None, steps=None, seed: int = 0,
                   temperature: float | None = None, obs_clip: str | None = None,
                   sampler: str = "cached"):
        """Build from objects already in memory (notebooks, tests)."""
        self = cls.__new__(cls)
        self._setup(model, fx, isae, execute, steps, seed, temperature, obs_clip, sampler)
        return self

    def _setup(self, model, fx, isae, execute, steps, seed, temperature, obs_clip,
               sampler) -> None:
        """``obs_clip``: the observation clip (default: the one the model's latents were
        encoded with); ``_keep``: how many earlier frames it needs."""
        from leapbot_lite.policy.model import SAMPLERS

        self.model, self.fx, self.isae = model, fx, isae
        rec = getattr(model, "record", None) or {}
        self.obs_clip = obs_clip or rec.get("latents", {}).get("obs_clip", "repeat")
        self._keep = clip_frames(fx, self.obs_clip) - 1
        self._history: list[dict] = []
        self.horizon = int(model.mot_cfg.horizon)
        self.execute = model.execute(execute)
        self.steps, self.seed = check_steps(steps), int(seed)
        self.temperature = model.temperature(temperature)
        check(sampler in SAMPLERS, "sampler", f"one of {SAMPLERS}", sampler)
        self.sampler = sampler
        self._queue: list[np.ndarray] = []
        self._info: dict = {}

    def settings(self) -> dict:
        """How this agent samples and executes (recorded beside every evaluation)."""
        return {"execute": self.execute, "euler_steps": self.steps,
                "temperature": self.temperature, "obs_clip": self.obs_clip,
                "sampler": self.sampler}

    def reset(self, env, obs) -> None:
        self.env = env
        self._queue, self._history, self._seen = [], [], None
        self._gen = torch.Generator().manual_seed(self.seed + int(getattr(env, "seed", 0) or 0))
        self.n_chunks = 0

    def predict(self, obs) -> np.ndarray:
        """One action chunk ``(H, 7)`` in real units for observation ``obs``."""
        z_obs = encode_observation(self.fx, self.isae, obs, previous=self._history,
                                   obs_clip=self.obs_clip)[0]  # (v, t', h, w, d_z)
        size = getattr(self.model.cfg, "raw_visual", 0)
        pixels = observation_pixels(obs, size) if size else None  # ablation (a)'s frames
        chunk = self.model.predict_chunk(z_obs, obs["proprio"], obs["instruction"], pixels=pixels,
                                         generator=self._gen, steps=self.steps,
                                         temperature=self.temperature, sampler=self.sampler)
        self._seen = (z_obs, obs["proprio"], obs["instruction"])
        return chunk.cpu().numpy().astype(np.float32)

    def imagined_future(self):
        """What the anchor imagines k steps after the last chunk's observation: latents
        ``(v, t', h, w, d_z)`` from the future head (``analysis.future_latents``), or None before
        the first chunk and for a policy without the semantic stream."""
        seen = getattr(self, "_seen", None)
        cfg = self.model.cfg
        if seen is None or not cfg.use_semantic or getattr(cfg, "raw_visual", 0):
            return None
        from leapbot_lite.policy.analysis import future_latents

        z_obs, proprio, instruction = seen
        text, mask = self.model.embed_text([instruction])
        ctx = self.model.batch_context({"text": text, "text_mask": mask, "proprio": torch.as_tensor(
            proprio, dtype=torch.float32).reshape(1, -1)})
        return future_latents(self.model, torch.as_tensor(z_obs)[None], ctx)[0]

    def act(self, obs) -> np.ndarray:
        self._new = not self._queue
        if self._new:
            chunk = self.predict(obs)
            self._queue = list(chunk[: self.execute])
            self.n_chunks += 1
            # the tool path the chunk implies: FK of each predicted joint target (for the viewer)
            tcp = np.stack([self.env.fk_tcp(a[:6]) for a in chunk]).astype(np.float32)
            self._info = {"predicted_tcp": tcp.tolist(), "executed": self.execute}
        # the camera frames of the last steps: the earlier frames of the next observation clip
        if self._keep:
            self._history = [*self._history, {v: obs[v] for v in ("third", "wrist")}][-self._keep:]
        return self._queue.pop(0)

    def step_info(self) -> dict:
        """Per step: the current chunk's predicted tool path, only on steps that made a chunk."""
        return dict(self._info, new_chunk=True) if self._new else {"new_chunk": False}


def predicted_paths(agent_info: list[dict]) -> list[tuple[int, np.ndarray, int]]:
    """``rollout(...)["agent_info"]`` -> viewer's ``predicted_tcp``: ``(step, (H, 3), R)`` list."""
    return [(step, np.asarray(info["predicted_tcp"], np.float32), int(info["executed"]))
            for step, info in enumerate(agent_info)
            if info.get("new_chunk") and "predicted_tcp" in info]
