"""``leapbot reproduce``: the whole pipeline, stage by stage through the engine's cache.

    demos -> suite -> base JEPA -> LoRA adaptation -> ISAE -> latents -> policy -> evaluation

then the tables (closed-loop success, seven-axis perturbations, ablations) and the efficiency
figure, written to ``OUT/results.json``, ``OUT/*.md`` and ``OUT/*.png``. Every stage is cached
by config hash (``engine.pipeline.ensure``) and every evaluation is recorded in
``results.json`` as soon as it finishes, so an interrupted run resumes where it stopped.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import logging
import os
import time
from pathlib import Path

from leapbot_lite.config import check, diff_configs, get_scale
from leapbot_lite.io import atomic_write_json, read_json
from leapbot_lite.sim.perturbations import PERTURBATION_AXES as _ALL_AXES

log = logging.getLogger(__name__)

RESULTS_VERSION = 1

# Training-data diversity (not in the paper, whose anchor's pretraining brings it): each demo
# episode draws every perturbation axis at up to this severity, half the test's 0.5, so that
# robustness must generalise beyond what training saw.
TRAIN_VARIATION = 0.25
# the axes that move neither an object nor the arm
_APPEARANCE = ("camera", "language", "lighting", "background", "noise")
# the swap readout (not in the paper): 8 step-0 windows per batch also take the object loss at
# t = 1, each for one of 3 other instructions in its own scene (policy.objects)
_SWAP = {"obj_t1_windows": 8, "obj_t1_alternatives": 3}
# the base JEPA against collapse (not in the paper, whose anchor is the pretrained V-JEPA 2.1):
# LeJEPA's SIGReg on the standardised pooled embedding (jepa.model.pooled_sigreg), no teacher
_SIGREG_ANCHOR = {"sigreg_weight": 1.0, "ema_start": 0.0, "ema_end": 0.0,
                  "train.batch_size": 128, "train.steps": 1200}


def _varied(axes, policy: dict | None = None, **demos) -> dict:
    """Demos varied along ``axes`` at TRAIN_VARIATION (plus ``demos``' own fields), and the
    ``policy`` fields when given."""
    spec = {"demos": {"perturb": {a: TRAIN_VARIATION for a in axes}, **demos}}
    return spec if policy is None else {**spec, "policy": dict(policy)}



def _no_dropout(axes, policy: dict, **demos) -> dict:
    """:func:`_varied`, the policy without proprio dropout plus ``policy``'s own fields."""
    return _varied(axes, {"proprio_dropout": 0.0, **policy}, **demos)


def _no_layout_no_dropout(policy: dict, **demos) -> dict:
    """:func:`_no_dropout` along every axis but the layout."""
    return _no_dropout([a for a in _ALL_AXES if a != "layout"], policy, **demos)


def _paper_plus(**fields) -> tuple:
    """A policy entry: the paper's settings (``paper_settings()``) with ``fields`` of ours on;
    resolved in :func:`variant_overrides`, so that importing this module imports no policy."""
    return ("paper", fields)


# Ablation variants as pipeline overrides (flags of the same code path, never code copies);
# VARIANT_LABELS says what each one is. "agent": how its policy is sampled (variant_agent).
VARIANTS: dict[str, dict] = {
    "full": {},
    "no_semantic": {"policy": {"use_semantic": False}},
    "raw_visual": {"policy": {"use_semantic": False, "raw_visual": 32}},
    "no_future": {"policy": {"lambda_s": 0.0, "lambda_f": 0.0}},
    "no_sigreg": {"isae": {"model.lambda_iso": 0.0}},
    "base_jepa": {"substitute": {"jepa-lora": "jepa"}},
    "sigreg_anchor": {"jepa": dict(_SIGREG_ANCHOR)},
    "paper_faithful_anchor": {"policy": "paper", "jepa": dict(_SIGREG_ANCHOR)},
    "paper_faithful": {"policy": "paper"},   # policy.model.paper_settings()
    "paper_step0_repeat": {"policy": _paper_plus(early_steps=1, early_repeat=80)},
    "paper_object_loss": {"policy": _paper_plus(lambda_obj=1.0)},
    "paper_proprio_dropout": {"policy": _paper_plus(proprio_dropout=0.5)},
    "paper_three_switches": {"policy": _paper_plus(lambda_obj=1.0, early_steps=1, early_repeat=80,
                                                   proprio_dropout=0.5)},
    "paper_object_step0": {"policy": _paper_plus(lambda_obj=1.0, early_steps=1, early_repeat=80)},
    "full_joint": {"agent": {"sampler": "joint"}},
    "parity": {"policy": {"mot.mask_variant": "parity"}},
    "varied_demos": _varied(_ALL_AXES),
    "varied_camera": _varied(["camera"]),
    "varied_camera_robot": _varied(["camera", "robot"]),
    "varied_no_robot": _varied([a for a in _ALL_AXES if a != "robot"]),
    "varied_appearance": _varied(_APPEARANCE),
    "varied_layout": _varied(["layout"]),
    "varied_layout_swap": _varied(["layout"], _SWAP),
    "varied_layout_swap_nodrop": _no_dropout(["layout"], _SWAP),
    "varied_layout_swap16": _varied(["layout"], {**_SWAP, "obj_t1_windows": 16}),
    "varied_camera_robot_nodrop": _no_dropout(["camera", "robot"], {}),
    "varied_appearance_robot_nodrop": _no_layout_no_dropout({}),
    "varied_appearance_robot_r16": _no_layout_no_dropout({"early_repeat": 16}),
    "varied_appearance_robot_12k": _no_layout_no_dropout({"train.steps": 12000}),
    "varied_appearance_robot_18k": _no_layout_no_dropout({"train.steps": 18000}),
    "varied_appearance_robot_3000": _no_layout_no_dropout({}, episodes=3000),
    "varied_appearance_robot_t1": _no_layout_no_dropout({"obj_t1_windows": 8}),
    "varied_appearance_robot_swap": _no_layout_no_dropout(_SWAP),
    "varied_appearance_robot_swap_18k": _no_layout_no_dropout({**_SWAP, "train.steps": 18000}),
    "varied_demos_nodrop_18k": _no_dropout(_ALL_AXES, {"train.steps": 18000}),
    "varied_demos_swap": _no_dropout(_ALL_AXES, _SWAP),
    "varied_demos_swap_18k": _no_dropout(_ALL_AXES, {**_SWAP, "train.steps": 18000}),
    "full_seed1": {"policy": {"train.seed": 1}},
    "full_seed2": {"policy": {"train.seed": 2}},
    "paper_faithful_seed1": {"policy": "paper", "policy_seed": 1},
    "paper_faithful_seed2": {"policy": "paper", "policy_seed": 2},
    # leave-one-out: one switch not in the paper (policy.model.NOT_IN_PAPER,
    # NOT_IN_PAPER_SAMPLING) set to the paper's value
    "no_object_loss": {"policy": {"lambda_obj": 0.0}},
    "uniform_windows": {"policy": {"early_steps": 0, "early_repeat": 1}},
    "no_proprio_dropout": {"policy": {"proprio_dropout": 0.0}},
    "shared_t": {"policy": {"independent_t": False}},
    "no_future_weight": {"policy": {"lambda_f": 0.0}},
    "temperature_1": {"agent": {"temperature": 1.0}},
    "execute_half": {"agent": {"execute_fraction": 0.5}},
}
# the variants trained on varied demonstrations (each also evaluated on every perturbation axis)
VARIED = tuple(v for v in VARIANTS if v.startswith("varied_"))
# variants evaluated on as many clean episodes as the full model (the others: ablation_episodes)
FULL_BUDGET = ("paper_faithful", "full_joint", "parity", "full_seed1", "full_seed2",
               "paper_faithful_seed1", "paper_faithful_seed2", "sigreg_anchor",
               "paper_faithful_anchor", "paper_step0_repeat", "paper_object_loss",
               "paper_proprio_dropout", "paper_three_switches", "paper_object_step0",
               *VARIED)
_SEV = f" (severity <= {TRAIN_VARIATION})"   # the end of the varied_* labels
_OTHER = "the step-0 object loss also at t = 1, for other instructions"
_ALL_NODROP = "full model, demos varied along all seven axes, no proprio dropout"
VARIANT_LABELS = {
    "full": "full model (semantic context + anchor dynamics, SIGReg ISAE, adapted JEPA)",
    "no_semantic": "no semantic context and no vision (instruction + proprio only)",
    "raw_visual": "(a) no semantic context: raw camera frames (32 px) + proprio",
    "no_future": "(b) semantic context, no future prediction (lambda_s = lambda_f = 0)",
    "no_sigreg": "ISAE without SIGReg",
    "base_jepa": "base JEPA (no Stage I LoRA adaptation)",
    "sigreg_anchor": "full model on a base JEPA trained with SIGReg on its standardised pooled "
                     "embedding, no EMA teacher, batch 128, 1200 steps",
    "paper_faithful_anchor": "the paper's objective and sampler on the sigreg_anchor base JEPA",
    "paper_faithful": "the paper's objective and sampler (no object loss, uniform windows, no "
                      "proprio dropout, lambda_f = 0, shared t, T = 1, R = H/2)",
    "full_joint": "full model sampled by joint denoising (no static cache)",
    "parity": "full model trained with the parity mask (cached = joint sampling)",
    "varied_demos": "full model on demonstrations varied along all seven axes" + _SEV,
    "varied_camera": "full model on demonstrations whose camera pose varies" + _SEV,
    "varied_camera_robot": "full model on demonstrations whose camera pose and robot start pose "
                           "vary" + _SEV,
    "varied_no_robot": "full model on demonstrations varied along every axis but the robot's start "
                       "pose" + _SEV,
    "varied_appearance": "full model on demonstrations varied along camera, language, lighting, "
                         "background and noise" + _SEV,
    "varied_layout": "full model on demonstrations whose object layout varies" + _SEV,
    "varied_layout_swap": f"the same as varied_layout, {_OTHER}",
    "varied_layout_swap_nodrop": "the same as varied_layout_swap, no proprio dropout",
    "varied_layout_swap16": "the same as varied_layout_swap, 16 step-0 windows per batch (not 8)",
    "varied_camera_robot_nodrop": "full model without proprio dropout, on demonstrations whose "
                                  "camera pose and robot start pose vary" + _SEV,
    "varied_appearance_robot_nodrop": "full model without proprio dropout, on demonstrations "
                                      "varied along every axis but the layout" + _SEV,
    "varied_appearance_robot_r16": "the same, step-0 windows drawn 16x (not 80x) as often",
    "varied_appearance_robot_12k": "the same as varied_appearance_robot_nodrop, 12000 steps",
    "varied_appearance_robot_18k": "the same as varied_appearance_robot_nodrop, 18000 steps",
    "varied_demos_nodrop_18k": f"{_ALL_NODROP}, 18000 steps",
    "varied_demos_swap": f"{_ALL_NODROP}, {_OTHER}",
    "varied_demos_swap_18k": f"the same as varied_demos_nodrop_18k, {_OTHER}",
    "varied_appearance_robot_3000": "the same as varied_appearance_robot_nodrop, 3000 demos",
    "varied_appearance_robot_t1": "the same as varied_appearance_robot_nodrop, the step-0 "
                                  "windows' object loss also read at t = 1",
    "varied_appearance_robot_swap": f"the same as varied_appearance_robot_nodrop, {_OTHER}",
    "varied_appearance_robot_swap_18k": "the same as varied_appearance_robot_swap, 18000 steps",
    "full_seed1": "full model, training seed 1",
    "full_seed2": "full model, training seed 2",
    "paper_step0_repeat": "the paper's objective and sampler with one switch of ours: step-0 "
                          "windows drawn 80x",
    "paper_object_loss": "the paper's objective and sampler with one switch of ours: the "
                         "object-position loss (lambda_obj = 1)",
    "paper_proprio_dropout": "the paper's objective and sampler with one switch of ours: proprio "
                             "dropout (p = 0.5)",
    "paper_three_switches": "the paper's objective and sampler with three switches of ours: the "
                            "object loss, the step-0 repeat and proprio dropout",
    "paper_object_step0": "the paper's objective and sampler with two switches of ours: the "
                          "object loss and the step-0 repeat",
    "paper_faithful_seed1": "the paper's objective and sampler, training seed 1",
    "paper_faithful_seed2": "the paper's objective and sampler, training seed 2",
    "no_object_loss": "full model without the object-position loss (lambda_obj = 0)",
    "uniform_windows": "full model with uniform window sampling (no step-0 repeat)",
    "no_proprio_dropout": "full model without proprio dropout",
    "shared_t": "full model with one shared timestep t_z = t_a",
    "no_future_weight": "full model with lambda_f = 0 (the paper's training table)",
    "temperature_1": "full model sampled from Gaussian noise (T = 1)",
    "execute_half": "full model executing R = H/2 actions per chunk",
}


@dataclasses.dataclass
class ReproduceConfig:
    """How much evaluation a reproduction runs at each scale."""

    episodes: int = 10            # clean closed-loop episodes of the full model
    perturb_episodes: int = 4     # episodes per perturbation axis
    perturb_level: float = 0.5    # one severity for the seven-axis table
    ablation_episodes: int = 10   # episodes per ablation variant
    bench_seconds: float = 2.0    # per latency measurement of the efficiency figure
    seed: int = 0

    def __post_init__(self):
        for name in ("episodes", "perturb_episodes", "ablation_episodes"):
            check(getattr(self, name) >= 1, name, ">= 1", getattr(self, name))
        check(0.0 < self.perturb_level <= 1.0, "perturb_level", "in (0, 1]", self.perturb_level)

    @classmethod
    def preset(cls, scale: str | None = None) -> "ReproduceConfig":
        scale = get_scale(scale)
        if scale == "toy":
            return cls(episodes=10, perturb_episodes=3, ablation_episodes=6, bench_seconds=1.0)
        if scale == "small":
            return cls(episodes=100, perturb_episodes=20, ablation_episodes=50, bench_seconds=4.0)
        return cls(episodes=500, perturb_episodes=100, ablation_episodes=200, bench_seconds=10.0)


def read_results(path: Path) -> dict:
    """``results.json`` as a dict (``{}`` when there is none); a ``ConfigError`` naming the
    file when it is unreadable or not a JSON object (it is left as it is)."""
    path = Path(path)
    if not path.exists():
        return {}
    data = read_json(path, "a results record (JSON object; move it away to start afresh)")
    check(isinstance(data, dict), str(path), "a results record (JSON object)",
          type(data).__name__)
    return data


def results_header(scale: str, cfg: "ReproduceConfig", overrides: dict | None = None) -> dict:
    """The settings a ``results.json`` is resumed under (a record with others is not reused);
    stage ``overrides`` (``--set``) are part of them when given."""
    header = {"version": RESULTS_VERSION, "scale": scale, "config": dataclasses.asdict(cfg)}
    if overrides:
        header["overrides"] = json.loads(json.dumps(overrides, sort_keys=True, default=str))
    return header


def parse_stage_sets(items) -> dict[str, dict[str, str]]:
    """``["policy.train.lr=3e-4"]`` -> ``{"policy": {"train.lr": "3e-4"}}``: every path starts
    with the stage it overrides (values are coerced when the configs resolve)."""
    from leapbot_lite.config import parse_assignments
    from leapbot_lite.engine.pipeline import PAPER_STAGES

    out: dict[str, dict[str, str]] = {}
    for key, text in parse_assignments(items).items():
        stage, _, path = key.partition(".")
        check(stage in PAPER_STAGES and bool(path), f"--set {key}",
              f"STAGE.FIELD with STAGE one of {list(PAPER_STAGES)}", key)
        out.setdefault(stage, {})[path] = text
    return out


def variant_overrides(variant: str, overrides: dict | None = None) -> dict:
    """The pipeline overrides of ``variant``: the run's ``overrides`` with the variant's own on
    top (stage by stage)."""
    from leapbot_lite.policy.model import paper_settings

    merged = {k: dict(v) for k, v in (overrides or {}).items()}
    spec = dict(VARIANTS[variant])
    seed = spec.pop("policy_seed", None)
    spec.pop("agent", None)  # evaluation settings (variant_agent), not stage overrides
    for stage, sub in spec.items():
        if sub == "paper" or isinstance(sub, tuple):  # "paper" or _paper_plus(...)
            sub = {**paper_settings(), **(sub[1] if isinstance(sub, tuple) else {})}
        merged[stage] = {**merged.get(stage, {}), **sub}
    if seed is not None:
        merged["policy"] = {**merged.get("policy", {}), "train.seed": seed}
    return merged


def variant_agent(variant: str) -> tuple:
    """How ``variant``'s policy is run in the closed loop: sorted ``(name, value)`` pairs of
    ``AgentFactory`` settings (``sampler``, ``temperature``, ``execute_fraction``); ``()`` =
    the policy's own."""
    return tuple(sorted(VARIANTS[variant].get("agent", {}).items()))


def resolve_variants(scale: str, variants, overrides: dict | None = None) -> dict[str, dict]:
    """``{variant: pipeline.resolve("policy", ...)}``: every stage config of every variant,
    resolved once for the whole reproduction."""
    from leapbot_lite.engine.pipeline import resolve

    return {v: resolve("policy", scale, variant_overrides(v, overrides)) for v in variants}


def check_results_file(out: str | Path, header: dict | None = None, force: bool = False) -> None:
    """Refuse an ``OUT`` whose ``results.json`` cannot be resumed, before any work: unreadable,
    or (given ``header``) written with other settings, unless ``force``."""
    path = Path(out) / "results.json"
    old = read_results(path)
    if header is None or not old or force:
        return
    diff = diff_configs(header, {k: old.get(k) for k in header})
    check(not diff, str(path), "a record of the same settings (use another --out, or --force "
          "to start a fresh record; the old one is kept as results.previous.json)",
          "; ".join(diff))


class Results:
    """``results.json``, rewritten atomically after every step (the resume record).

    A record written with other settings is refused (``check_results_file``) unless ``force``;
    then it is kept as ``results.previous.json`` and a fresh record starts."""

    def __init__(self, path: Path, header: dict, force: bool = False):
        self.path = path
        check_results_file(path.parent, header, force)
        old = read_results(path)
        same = {k: old.get(k) for k in header} == header
        if old and not same:
            os.replace(path, path.with_name("results.previous.json"))
            log.warning("%s was written with other settings: kept as results.previous.json, "
                        "starting a fresh record", path)
        self.data = old if same else dict(header)
        self.data.setdefault("evaluations", {})
        self.save()

    def get(self, key: str):
        return self.data["evaluations"].get(key)

    def put(self, key: str, value: dict) -> None:
        self.data["evaluations"][key] = value
        self.save()

    def save(self) -> None:
        atomic_write_json(self.path, self.data)


def policy_for(plan: dict, scale: str, progress: bool = True) -> Path:
    """The policy artifact of a resolved variant (``resolve_variants``), built if needed."""
    from leapbot_lite.engine.pipeline import ensure

    return ensure("policy", scale, progress=progress, configs=plan)


@functools.lru_cache(maxsize=8)
def _agent_factory(policy_dir: str, seed: int, agent: tuple = ()):
    """One loaded agent per policy and agent settings (``variant_agent``) for all of a run's
    evaluations (cleared by each reproduce); ``execute_fraction`` becomes R = fraction * H."""
    from leapbot_lite.evaluation.cli_eval import make_agent_factory
    from leapbot_lite.evaluation.evaluate import read_policy_record

    kw = dict(agent)
    if "execute_fraction" in kw:
        horizon = read_policy_record(policy_dir)["mot"]["horizon"]
        kw["execute"] = max(1, round(kw.pop("execute_fraction") * horizon))
    return make_agent_factory(policy_dir, seed=seed, **kw)


_POOLS: dict = {}  # (policy dir, seed, agent settings) -> workers.RolloutPool, for one reproduce


def _pool(policy_dir: Path, world, seed: int, agent: tuple = ()):
    """One pool of rollout processes per policy and agent settings for a run's evaluations."""
    from leapbot_lite.evaluation.workers import RolloutPool, default_workers

    key = (str(policy_dir), seed, agent)
    if key not in _POOLS:
        _POOLS[key] = RolloutPool(_agent_factory(str(policy_dir), seed, agent), world,
                                  default_workers())
    return _POOLS[key]


def _close_pools() -> None:
    for pool in _POOLS.values():
        pool.close()
    _POOLS.clear()


def _evaluate_cached(results: Results, key: str, policy_dir: Path, world, episodes: int,
                     seed: int, perturb: dict | None, save_dir: Path | None, progress: bool,
                     agent: tuple = ()) -> dict:
    """``evaluate`` in ``world`` in the policy's pool of rollout processes, unless ``results``
    already holds this evaluation."""
    from leapbot_lite.evaluation.evaluate import evaluate

    factory = _agent_factory(str(policy_dir), seed, agent)
    prior = results.get(key)
    if (prior and prior.get("policy") == policy_dir.name and prior.get("episodes") == episodes
            and prior.get("agent") == factory(None).settings()):
        return prior
    res = evaluate(factory, world, episodes, seed, perturb, save_dir=save_dir,
                   progress_bar=progress, desc=key, pool=_pool(policy_dir, world, seed, agent))
    res.pop("per_episode", None) if episodes > 200 else None
    res["policy"] = policy_dir.name
    results.put(key, res)
    return res


def _evaluate_expert(results: Results, world, episodes: int, seed: int, progress: bool):
    """The scripted expert on the same held-out seeds: the ceiling of every table."""
    from leapbot_lite.evaluation.evaluate import evaluate
    from leapbot_lite.evaluation.workers import default_workers
    from leapbot_lite.sim import Expert

    prior = results.get("expert/clean")
    if prior and prior.get("episodes") == episodes:
        return prior
    res = evaluate(Expert, world, episodes, seed, None, progress_bar=progress,
                   desc="expert/clean", workers=default_workers())
    results.put("expert/clean", res)
    return res


def ablation_variants(ablations) -> list[str]:
    """``False``/``None`` -> [], ``True``/``"all"`` -> every variant but ``full``, or a list of
    names (validated) in the order of ``VARIANTS``."""
    others = [v for v in VARIANTS if v != "full"]
    if not ablations:
        return []
    if ablations is True or ablations == "all":
        return others
    names = [ablations] if isinstance(ablations, str) else list(ablations)
    for name in names:
        check(name in others, "ablation variant", f"one of {others}", name)
    return [v for v in others if v in names]


def reproduce(scale: str | None = None, out: str | Path = "runs/reproduce", ablations=False,
              cfg: ReproduceConfig | None = None, progress: bool = True,
              force: bool = False, overrides: dict | None = None) -> dict:
    """Run the pipeline and the evaluations; return the ``results.json`` content.

    ``ablations``: ``False`` (none), ``True`` / ``"all"``, or a list of variant names.
    ``overrides``: ``{stage: {dotted field: value}}`` for every variant. Every stage config of
    every variant is resolved once, before anything runs; an ``out`` whose ``results.json`` has
    other settings is refused unless ``force``."""
    from leapbot_lite.evaluation.evaluate import check_out_dir

    scale = get_scale(scale)
    check(scale in ("toy", "small"), "scale", "toy or small (paper is meta-device only)", scale)
    chosen = ablation_variants(ablations)   # refused before any stage is built
    plans = resolve_variants(scale, ["full", *chosen], overrides)  # the one resolution
    worlds = {v: plan["demos"].world_config() for v, plan in plans.items()}
    _agent_factory.cache_clear()   # policy directories may have been rebuilt since
    cfg = cfg or ReproduceConfig.preset(scale)
    out = check_out_dir(out, "out")
    out.mkdir(parents=True, exist_ok=True)
    results = Results(out / "results.json", results_header(scale, cfg, overrides), force)

    try:
        return _reproduce(scale, out, chosen, plans, worlds, cfg, results, progress)
    finally:
        _close_pools()


def _reproduce(scale, out, chosen, plans, worlds, cfg, results, progress) -> dict:
    """The stages, then the evaluations, recorded in ``results`` (see :func:`reproduce`)."""
    from leapbot_lite.engine.pipeline import ensure
    from leapbot_lite.evaluation import tables

    timings = results.data.setdefault("stage_wall_s", {})
    t0 = time.perf_counter()
    for stage in ("demos", "suite", "jepa", "jepa-lora", "isae", "latents", "policy"):
        ts = time.perf_counter()
        path = ensure(stage, scale, progress=progress, configs=plans["full"])
        timings.setdefault(stage, round(time.perf_counter() - ts, 1))
        results.data.setdefault("artifacts", {})[stage] = str(path)
        results.save()
    full = Path(results.data["artifacts"]["policy"])
    summary = json.loads((full / "done.json").read_text())["summary"]
    results.data["policy_summary"] = {k: v for k, v in summary.items() if k != "history"}

    main = _evaluate_cached(results, "full/clean", full, worlds["full"], cfg.episodes, cfg.seed,
                            None, out / "rollouts" / "full", progress)
    log.info("full model: success %.3f %s", main["success_rate"], main["ci95"])
    _evaluate_expert(results, worlds["full"], cfg.episodes, cfg.seed, progress)

    variants = ["full"] + [v for v in ("raw_visual", "no_semantic", *VARIED) if v in chosen]
    for variant in variants:
        pdir = full if variant == "full" else policy_for(plans[variant], scale, progress)
        for axis in _ALL_AXES:
            _evaluate_cached(results, f"{variant}/perturb/{axis}", pdir, worlds[variant],
                             cfg.perturb_episodes, cfg.seed, {axis: cfg.perturb_level}, None,
                             progress)
    if chosen:
        for variant in chosen:
            pdir = policy_for(plans[variant], scale, progress)
            n = cfg.episodes if variant in FULL_BUDGET else cfg.ablation_episodes
            _evaluate_cached(results, f"{variant}/clean", pdir, worlds[variant], n, cfg.seed,
                             None, None, progress, variant_agent(variant))
        _evaluate_cached(results, "full/clean-ablation-budget", full, worlds["full"],
                         cfg.ablation_episodes, cfg.seed, None, None, progress)

    if "efficiency" not in results.data:
        results.data["efficiency"] = tables.efficiency_measurements(cfg.bench_seconds)
    results.data["wall_s"] = round(results.data.get("wall_s", 0) + time.perf_counter() - t0, 1)
    results.save()
    tables.write_all(results.data, out)
    return results.data
