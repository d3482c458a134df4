"""Pipeline stage ``demos``: expert demonstrations of the UR5 world (first stage of the pipeline).

``config(scale)``: the :class:`DemoConfig` preset; ``build(ctx)``: the episode directory in
``ctx.out_dir`` (interrupted builds resume), returns the summary of
:func:`~leapbot_lite.data.demos.generate_demos`.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field
from typing import Any

from leapbot_lite.config import EVAL_SEED_OFFSET, check, get_scale

# Episode counts per scale. small: 1000 scene layouts (docs/experiments.md); paper: LIBERO's
# protocol of 50 expert demonstrations per task over the 40 LIBERO tasks the paper trains on
# (section "Experiments", LIBERO & LIBERO-plus; never generated here).
EPISODES = {"toy": 20, "small": 1000, "paper": 2000}

# DART burst noise (sim.dart; not in the paper, whose demonstrations are clean).
ACTION_NOISE = {"toy": None, "small": {"sigma": 0.04, "p_start": 0.05}, "paper": None}


@dataclass
class DemoConfig:
    """What the ``demos`` stage generates.

    episodes: number of episodes (seeds ``seed .. seed + episodes - 1``, all stored).
    seed: first episode seed (demonstrations live below ``config.EVAL_SEED_OFFSET``).
    perturb: axis -> severity in [0, 1] applied to every episode (empty = the clean world).
    world: overrides of ``sim.WorldConfig.preset(scale)`` fields, e.g. ``{"image_size": 32}``.
    scale: the scale whose world preset is used.
    sim_version: ``sim.SIM_VERSION`` when the preset was made (keys the artifact cache).
    action_noise: fields of :class:`~leapbot_lite.sim.dart.ActionNoise`; ``None`` = clean.
    """

    episodes: int
    seed: int = 0
    perturb: dict[str, float] = field(default_factory=dict)
    world: dict[str, Any] = field(default_factory=dict)
    scale: str = "toy"
    sim_version: int = 0
    action_noise: dict | None = None

    def __post_init__(self):
        check(isinstance(self.episodes, int) and self.episodes >= 1, "episodes", "an int >= 1",
              self.episodes)
        check(isinstance(self.seed, int) and 0 <= self.seed, "seed", "a non-negative int",
              self.seed)
        check(self.seed + self.episodes <= EVAL_SEED_OFFSET, "seed + episodes",
              f"<= EVAL_SEED_OFFSET ({EVAL_SEED_OFFSET}, evaluation seeds start there)",
              self.seed + self.episodes)
        check(isinstance(self.perturb, dict), "perturb", "a dict axis -> severity", self.perturb)
        for axis, level in self.perturb.items():
            check(isinstance(level, (int, float)) and 0.0 <= level <= 1.0, f"perturb.{axis}",
                  "a severity in [0, 1]", level)
        check(isinstance(self.world, dict), "world", "a dict of WorldConfig overrides", self.world)
        check(self.action_noise is None or isinstance(self.action_noise, dict), "action_noise",
              "None or a dict of sim.dart.ActionNoise fields", self.action_noise)
        get_scale(self.scale)

    @classmethod
    def preset(cls, scale: str) -> DemoConfig:
        scale = get_scale(scale)
        noise = ACTION_NOISE[scale]
        from leapbot_lite import sim

        return cls(episodes=EPISODES[scale], scale=scale, sim_version=sim.SIM_VERSION,
                   action_noise=dict(noise) if noise is not None else None)

    def world_config(self):
        """``sim.WorldConfig.preset(scale)`` with :attr:`world` applied (imports the sim)."""
        from leapbot_lite.sim import WorldConfig

        base = WorldConfig.preset(self.scale)
        names = {f.name for f in dataclasses.fields(base)}
        for key in self.world:
            check(key in names, f"world.{key}", f"a WorldConfig field ({sorted(names)})", key)
        return dataclasses.replace(base, **self.world)


def recorded_world(demos_dir):
    """The ``sim.WorldConfig`` a demos directory was generated with (its manifest's
    ``generator.world``): policies are evaluated in the world they were trained in."""
    from leapbot_lite.data.episodes import read_manifest
    from leapbot_lite.sim import WorldConfig

    world = read_manifest(demos_dir).get("generator", {}).get("world")
    check(isinstance(world, dict), f"{demos_dir}/manifest.json generator.world",
          "the recorded WorldConfig fields", world)
    # a manifest without ``fruit_layout`` was generated with "uniform"
    world = {"fruit_layout": "uniform", **world}
    names = {f.name for f in dataclasses.fields(WorldConfig)}
    unknown = sorted(set(world) - names)
    check(not unknown, f"{demos_dir}/manifest.json generator.world", "fields of WorldConfig",
          unknown)
    return WorldConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in world.items()})


def config(scale: str) -> DemoConfig:
    return DemoConfig.preset(scale)


def default_workers(env: str = "LEAPBOT_DEMO_WORKERS") -> int:
    """Rollout processes: ``$env``, else ``min(2, cpu count)`` (the bytes do not depend on it)."""
    value = os.environ.get(env)
    if value is None:
        return max(1, min(2, os.cpu_count() or 1))
    check(value.isdigit() and int(value) >= 1, env, "an int >= 1", value)
    return int(value)


def build(ctx) -> dict:
    """Generate the demonstrations into ``ctx.out_dir``; returns the generation summary."""
    from leapbot_lite.data.demos import generate_demos

    cfg: DemoConfig = ctx.config
    return generate_demos(ctx.out_dir, cfg.world_config(), episodes=cfg.episodes, seed=cfg.seed,
                          perturb=cfg.perturb or None, progress=ctx.progress,
                          workers=default_workers(), action_noise=cfg.action_noise)
