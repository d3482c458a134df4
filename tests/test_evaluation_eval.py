import json

import pytest

from leapbot_lite.config import EVAL_SEED_OFFSET, ConfigError
from leapbot_lite.evaluation.evaluate import eval_seeds, evaluate
from leapbot_lite.sim.perturbations import parse_perturb
from leapbot_lite.evaluation import tables


def test_eval_seeds_never_overlap_demos():
    seeds = eval_seeds(0, 5)
    assert seeds[0] == EVAL_SEED_OFFSET and len(set(seeds)) == 5
    with pytest.raises(ConfigError, match="seed"):
        eval_seeds(-1, 3)


def test_parse_perturb_validates():
    assert parse_perturb(["lighting=0.5", "camera=1"]) == {"lighting": 0.5, "camera": 1.0}
    with pytest.raises(ConfigError, match="axis"):
        parse_perturb(["gravity=0.5"])
    with pytest.raises(ConfigError, match="lighting"):
        parse_perturb(["lighting=2"])
    with pytest.raises(ConfigError, match="AXIS=LEVEL"):
        parse_perturb(["lighting"])


def test_evaluate_expert_saves_viewable_rollouts(tmp_path):
    from leapbot_lite.data import EpisodeDir
    from leapbot_lite.sim import Expert, WorldConfig

    res = evaluate(Expert, WorldConfig.preset("toy"), episodes=2, seed=0, save_dir=tmp_path,
                   save=1, progress_bar=False)
    assert res["episodes"] == 2 and 0.0 <= res["success_rate"] <= 1.0
    lo, hi = res["ci95"]
    assert lo <= res["success_rate"] <= hi
    assert sum(res["failure_reasons"].values()) == 2 - res["successes"]
    d = EpisodeDir(tmp_path)
    assert len(d) == 1 and d.episode(0)["meta"]["seed"] == EVAL_SEED_OFFSET
    json.dumps(res)  # JSON-able


def test_an_agent_s_sampling_settings_are_recorded_with_its_evaluation():
    from leapbot_lite.sim import Expert, WorldConfig

    class Settled(Expert):
        def settings(self):
            return {"execute": 8, "euler_steps": None, "temperature": 0.0}

    res = evaluate(Settled, WorldConfig.preset("toy"), episodes=1, seed=0, progress_bar=False)
    assert res["agent"] == {"execute": 8, "euler_steps": None, "temperature": 0.0}
    assert "agent" not in evaluate(Expert, WorldConfig.preset("toy"), episodes=1, seed=0,
                                   progress_bar=False)


def _fake_results():
    ev = {"full/clean": {"success_rate": 0.8, "ci95": [0.6, 0.9], "episodes": 10,
                         "mean_length": 50.0, "failure_reasons": {"timeout": 2}},
          "expert/clean": {"success_rate": 1.0, "ci95": [0.7, 1.0], "episodes": 10,
                           "mean_length": 45.0, "failure_reasons": {}}}
    for a in tables.AXES:
        ev[f"full/perturb/{a}"] = {"success_rate": 0.5, "ci95": [0.2, 0.8], "episodes": 4}
    ev["no_sigreg/clean"] = {"success_rate": 0.6, "ci95": [0.3, 0.8], "episodes": 10}
    eff = {s: {"params_total": 1000, "params_inference": 500, "joint_ms": 10.0,
               "cached_ms": 2.0, "ratio": 0.2, "ideal_ratio": 0.1, "threads": 1}
           for s in ("toy", "small")}
    eff["paper"] = {"params_total": 5e9, "params_inference": 2.5e9,
                    "paper_reported_params": 2.9e9, "paper_reported_latency_ms": 546.0}
    return {"scale": "toy", "config": {"perturb_level": 0.5, "perturb_episodes": 4},
            "evaluations": ev, "efficiency": eff}


def test_tables_show_ours_beside_paper(tmp_path):
    r = _fake_results()
    written = tables.write_all(r, tmp_path)
    names = {p.name for p in written}
    assert {"main.md", "perturbation.md", "ablations.md", "efficiency.md", "efficiency.png"} <= names
    pert = (tmp_path / "perturbation.md").read_text()
    assert "| ours: full model | 4 | 50 | 50 |" in pert and "73.1" in pert  # paper avg beside ours
    abl = (tmp_path / "ablations.md").read_text()
    assert "60.0 [30, 80] (n=10)" in abl and "91.4" in abl and "not run" in abl
    assert "47.7" in abl and "90.7" in abl  # tab:ablation_1 beside the context rows


def test_ablation_variant_selection():
    from leapbot_lite.config import ConfigError
    from leapbot_lite.evaluation.reproduce import VARIANTS, ablation_variants

    everything = [v for v in VARIANTS if v != "full"]
    assert ablation_variants(False) == ablation_variants(None) == []
    assert ablation_variants(True) == ablation_variants("all") == everything
    assert ablation_variants(["no_future", "no_semantic"]) == ["no_semantic", "no_future"]
    with pytest.raises(ConfigError, match="ablation variant"):
        ablation_variants(["full"])


def test_a_policy_is_evaluated_in_the_world_of_its_demos(tmp_path):
    """policy.json -> latents -> demos manifest: the recorded layout and image size are used;
    a manifest older than ``fruit_layout`` means "uniform"; a recorded ``world`` wins; a policy
    with neither a recorded world nor its demos is refused (no preset guessed from a scale)."""
    from leapbot_lite.data.episodes import new_manifest, write_manifest
    from leapbot_lite.evaluation.evaluate import policy_world

    def policy_on(world: dict | None, name: str, recorded: dict | None = None):
        demos, pol = tmp_path / f"demos_{name}", tmp_path / f"policy_{name}"
        demos.mkdir(), pol.mkdir()
        if world is not None:
            write_manifest(demos, new_manifest({"world": world, "seed": 0}, "sig"))
        rec = {"latents": {"sources": {"demos": {"path": str(demos)}}}}
        if recorded is not None:
            rec["world"] = recorded
        (pol / "policy.json").write_text(json.dumps(rec))
        return pol

    base = {"fruits": ["banana", "apple"], "image_size": 16, "max_steps": 30}
    w = policy_world(policy_on({**base, "fruit_layout": "slots"}, "slots"))
    assert (w.fruit_layout, w.image_size, w.max_steps, w.fruits) == (
        "slots", 16, 30, ("banana", "apple"))
    assert policy_world(policy_on(base, "old")).fruit_layout == "uniform"
    assert policy_world(policy_on(None, "own", {**base, "image_size": 24})).image_size == 24
    with pytest.raises(ConfigError, match="policy.json world.*is gone"):
        policy_world(policy_on(None, "gone"))
    with pytest.raises(ConfigError, match="generator.world"):
        policy_world(policy_on({**base, "gravity": 1}, "bad"))


def test_the_euler_steps_given_are_the_ones_run_and_recorded():
    """0 used to fall back to the default while 0 was recorded; now it is refused."""
    from types import SimpleNamespace

    from leapbot_lite.evaluation.agent import WorldActionAgent

    model = SimpleNamespace(mot_cfg=SimpleNamespace(horizon=8), execute=lambda r: r or 8,
                            temperature=lambda t: t or 0.0)
    agent = WorldActionAgent.from_model(model, None, None, steps=3)
    assert agent.settings()["euler_steps"] == 3
    assert WorldActionAgent.from_model(model, None, None).settings()["euler_steps"] is None
    for bad in (0, -1, 2.5):
        with pytest.raises(ConfigError, match="euler_steps"):
            WorldActionAgent.from_model(model, None, None, steps=bad)


def test_reproduce_refuses_bad_arguments_before_any_stage(tmp_path, monkeypatch):
    from leapbot_lite.engine import pipeline
    from leapbot_lite.evaluation.reproduce import reproduce

    def no_work(*a, **k):
        raise AssertionError("a stage was built before the arguments were checked")

    monkeypatch.setattr(pipeline, "ensure", no_work)
    with pytest.raises(ConfigError, match="bogus"):
        reproduce("toy", tmp_path / "a", ablations=["bogus"], progress=False)
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "results.json").write_text("{")
    with pytest.raises(ConfigError, match="results.json"):
        reproduce("toy", tmp_path / "b", progress=False)
    assert (tmp_path / "b" / "results.json").read_text() == "{"
    assert not (tmp_path / "a").exists()


def test_rollouts_are_saved_only_where_nothing_else_is_overwritten(tmp_path):
    from leapbot_lite.evaluation.evaluate import check_rollout_dir

    check_rollout_dir(tmp_path / "new")
    (tmp_path / "earlier").mkdir()
    (tmp_path / "earlier" / "manifest.json").write_text(json.dumps(
        {"generator": {"kind": "evaluation"}, "episodes": []}))
    check_rollout_dir(tmp_path / "earlier")              # an earlier evaluation's: replaced
    (tmp_path / "demos").mkdir()
    (tmp_path / "demos" / "manifest.json").write_text(json.dumps(
        {"generator": {"kind": "demos"}, "episodes": []}))
    (tmp_path / "file").write_text("x")
    for bad in ("demos", "file", "file/below"):
        with pytest.raises(ConfigError, match="save_dir"):
            check_rollout_dir(tmp_path / bad)


def test_reproduce_with_force_keeps_the_old_record(tmp_path):
    """``--force`` into an OUT whose results.json has other settings: the old record is moved to
    results.previous.json byte for byte, and a fresh record starts."""
    from leapbot_lite.evaluation.reproduce import ReproduceConfig, Results, results_header

    header = results_header("toy", ReproduceConfig.preset("toy"))
    old = dict(header, config=dict(header["config"], episodes=99), evaluations={"a": {"n": 1}})
    path = tmp_path / "results.json"
    path.write_text(json.dumps(old))
    before = path.read_bytes()
    with pytest.raises(ConfigError, match="episodes"):
        Results(path, header)
    assert path.read_bytes() == before
    r = Results(path, header, force=True)
    assert (tmp_path / "results.previous.json").read_bytes() == before
    assert r.data["evaluations"] == {} and json.loads(path.read_text())["config"] == header["config"]


def test_reproduce_no_progress_reaches_the_run(tmp_path, monkeypatch, capsys):
    from leapbot_lite import cli
    from leapbot_lite.evaluation import reproduce as rep

    seen = {}

    def fake(scale, out, **kw):
        seen.update(kw)
        return {"evaluations": {"full/clean": {"success_rate": 0.0, "ci95": [0, 1],
                                               "episodes": 1}}, "wall_s": 0.0}

    monkeypatch.setattr(rep, "reproduce", fake)
    assert cli.main(["reproduce", "--scale", "toy", "--out", str(tmp_path / "r"),
                     "--no-progress"]) == 0
    assert seen["progress"] is False
    assert cli.main(["reproduce", "--scale", "toy", "--out", str(tmp_path / "r")]) == 0
    assert seen["progress"] is True
    # the toy run's last lines: its success, then where the trained small weights are
    out, err = capsys.readouterr()
    assert out.strip().splitlines()[-1].startswith("full model success 0.000")
    assert "--pretrained small" in err.strip().splitlines()[-1]
    assert cli.main(["reproduce", "--scale", "toy", "--out", str(tmp_path / "r"), "--json"]) == 0
    out, err = capsys.readouterr()
    assert json.loads(out)["success_rate"] == 0.0 and "--pretrained" not in err


def test_variants_that_reuse_or_rebuild_the_full_models_stages():
    from leapbot_lite.engine.pipeline import stage_key
    from leapbot_lite.evaluation.reproduce import (TRAIN_VARIATION, resolve_variants,
                                                   variant_agent)
    from leapbot_lite.sim.perturbations import PERTURBATION_AXES

    names = ["full", "full_joint", "raw_visual", "varied_demos", "varied_camera",
             "varied_camera_robot", "varied_no_robot", "varied_appearance", "full_seed1",
             "varied_camera_robot_nodrop", "varied_layout", "varied_appearance_robot_nodrop",
             "varied_appearance_robot_r16", "varied_appearance_robot_12k",
             "varied_appearance_robot_18k", "varied_demos_nodrop_18k",
             "varied_appearance_robot_3000", "varied_appearance_robot_t1",
             "varied_appearance_robot_swap", "varied_appearance_robot_swap_18k",
             "varied_demos_swap_18k", "varied_demos_swap", "varied_layout_swap",
             "varied_layout_swap16", "varied_layout_swap_nodrop"]
    plans = resolve_variants("small", names)
    key = {v: {s: stage_key(s, "small", configs=plans[v]) for s in ("demos", "latents", "policy")}
           for v in names}
    # joint denoising samples the full model's own policy
    assert key["full_joint"] == key["full"] and variant_agent("full_joint") == (("sampler", "joint"),)
    assert variant_agent("full") == ()
    # the raw-visual ablation and another seed retrain the policy on the same latents
    for v in ("raw_visual", "full_seed1"):
        assert key[v]["latents"] == key["full"]["latents"]
        assert key[v]["policy"] != key["full"]["policy"]
    assert plans["raw_visual"]["policy"].raw_visual > 0
    assert not plans["raw_visual"]["policy"].use_semantic
    assert plans["full_seed1"]["policy"].train.seed == 1
    # varied demonstrations: every axis, none above the training bound, new demos onwards
    perturb = plans["varied_demos"]["demos"].perturb
    assert set(perturb) == set(PERTURBATION_AXES) and max(perturb.values()) <= TRAIN_VARIATION < 0.5
    assert plans["full"]["demos"].perturb == {}
    assert key["varied_demos"]["demos"] != key["full"]["demos"]
    assert plans["varied_camera"]["demos"].perturb == {"camera": TRAIN_VARIATION}
    assert set(plans["varied_no_robot"]["demos"].perturb) == set(PERTURBATION_AXES) - {"robot"}
    assert plans["varied_camera_robot"]["demos"].perturb == {"camera": TRAIN_VARIATION,
                                                             "robot": TRAIN_VARIATION}
    assert set(plans["varied_appearance"]["demos"].perturb) == set(PERTURBATION_AXES) - {
        "robot", "layout"}
    assert len({key[v]["demos"] for v in ("full", "varied_demos", "varied_camera",
                                          "varied_camera_robot", "varied_no_robot",
                                          "varied_appearance", "varied_layout")}) == 7
    assert plans["varied_layout"]["demos"].perturb == {"layout": TRAIN_VARIATION}
    # the no-dropout row retrains only the policy of the camera + start pose run
    v = "varied_camera_robot_nodrop"
    assert key[v]["latents"] == key["varied_camera_robot"]["latents"]
    assert key[v]["policy"] != key["varied_camera_robot"]["policy"]
    assert plans[v]["policy"].proprio_dropout == 0.0
    # the two all-but-layout rows share demos and latents, and differ in the step-0 draws
    a, b = "varied_appearance_robot_nodrop", "varied_appearance_robot_r16"
    assert set(plans[a]["demos"].perturb) == set(PERTURBATION_AXES) - {"layout"}
    assert key[a]["latents"] == key[b]["latents"] and key[a]["policy"] != key[b]["policy"]
    assert (plans[a]["policy"].early_repeat, plans[b]["policy"].early_repeat) == (80, 16)
    c = "varied_appearance_robot_12k"
    assert key[c]["latents"] == key[a]["latents"] and plans[c]["policy"].train.steps == 12000
    d = "varied_appearance_robot_18k"
    assert key[d]["latents"] == key[a]["latents"] and plans[d]["policy"].train.steps == 18000
    # all seven axes for 18000 steps: the varied_demos data, its own policy
    e = "varied_demos_nodrop_18k"
    assert key[e]["latents"] == key["varied_demos"]["latents"]
    assert plans[e]["policy"].train.steps == 18000 and plans[e]["policy"].proprio_dropout == 0.0
    # three times the demonstrations: their own data, the same recipe otherwise
    g = "varied_appearance_robot_3000"
    assert plans[g]["demos"].episodes == 3000 and plans[a]["demos"].episodes == 1000
    assert plans[g]["demos"].perturb == plans[a]["demos"].perturb
    assert key[g]["latents"] != key[a]["latents"]
    assert plans[g]["policy"].proprio_dropout == 0.0 and plans[g]["policy"].train.steps == 6000
    # the step-0 object loss also at t = 1: the same data, its own policy
    h = "varied_appearance_robot_t1"
    assert key[h]["latents"] == key[a]["latents"] and key[h]["policy"] != key[a]["policy"]
    assert plans[h]["policy"].obj_t1_windows == 8 and plans[a]["policy"].obj_t1_windows == 0
    w = "varied_appearance_robot_swap"
    assert key[w]["latents"] == key[a]["latents"] and key[w]["policy"] != key[h]["policy"]
    assert (plans[w]["policy"].obj_t1_windows, plans[w]["policy"].obj_t1_alternatives) == (8, 3)
    x = "varied_appearance_robot_swap_18k"
    assert key[x]["latents"] == key[a]["latents"] and key[x]["policy"] != key[w]["policy"]
    assert plans[x]["policy"].train.steps == 18000
    assert (plans[x]["policy"].obj_t1_windows, plans[x]["policy"].obj_t1_alternatives) == (8, 3)
    # the same readout on the seven-axis data: varied_demos_nodrop_18k's latents, its own policy
    z = "varied_demos_swap_18k"
    assert key[z]["latents"] == key[e]["latents"] and key[z]["policy"] != key[e]["policy"]
    assert plans[z]["policy"].train.steps == 18000 and plans[z]["policy"].proprio_dropout == 0.0
    assert (plans[z]["policy"].obj_t1_windows, plans[z]["policy"].obj_t1_alternatives) == (8, 3)
    # the same at the preset's 6000 steps: the same latents, its own policy
    zs = "varied_demos_swap"
    assert key[zs]["latents"] == key[e]["latents"] and key[zs]["policy"] != key[z]["policy"]
    assert plans[zs]["policy"].train.steps == 6000 and plans[zs]["policy"].proprio_dropout == 0.0
    assert (plans[zs]["policy"].obj_t1_windows, plans[zs]["policy"].obj_t1_alternatives) == (8, 3)
    # the same readout on the layout-varied data: varied_layout's latents and dropout
    y = "varied_layout_swap"
    assert key[y]["latents"] == key["varied_layout"]["latents"]
    assert key[y]["policy"] != key["varied_layout"]["policy"]
    assert plans[y]["policy"].proprio_dropout == plans["varied_layout"]["policy"].proprio_dropout
    assert (plans[y]["policy"].obj_t1_windows, plans[y]["policy"].obj_t1_alternatives) == (8, 3)
    y16 = "varied_layout_swap16"
    assert key[y16]["latents"] == key[y]["latents"] and key[y16]["policy"] != key[y]["policy"]
    assert (plans[y16]["policy"].obj_t1_windows, plans[y16]["policy"].obj_t1_alternatives) == (16, 3)
    yn = "varied_layout_swap_nodrop"
    assert key[yn]["latents"] == key[y]["latents"] and key[yn]["policy"] != key[y]["policy"]
    assert plans[yn]["policy"].proprio_dropout == 0.0 and plans[y]["policy"].proprio_dropout == 0.5
    assert (plans[yn]["policy"].obj_t1_windows, plans[yn]["policy"].obj_t1_alternatives) == (8, 3)


def test_leave_one_out_variants_cover_every_switch_not_in_the_paper():
    from leapbot_lite.engine.pipeline import stage_key
    from leapbot_lite.evaluation.reproduce import resolve_variants, variant_agent
    from leapbot_lite.policy.model import NOT_IN_PAPER, NOT_IN_PAPER_SAMPLING, paper_settings

    trained = {"no_object_loss": {"lambda_obj"}, "uniform_windows": {"early_steps", "early_repeat"},
               "no_proprio_dropout": {"proprio_dropout"}, "shared_t": {"independent_t"},
               "no_future_weight": {"lambda_f"}}
    sampled = {"temperature_1": "temperature", "execute_half": "execute_fraction"}
    paper = paper_settings()
    plans = resolve_variants("small", ["full", *trained, *sampled])
    full = plans["full"]["policy"]
    for v, fields in trained.items():  # exactly its own switches, set to the paper's values
        pol = plans[v]["policy"]
        assert {f for f in NOT_IN_PAPER if getattr(pol, f) != getattr(full, f)} == fields
        assert all(getattr(pol, f) == paper[f] for f in fields)
    assert set().union(*trained.values()) == set(NOT_IN_PAPER)
    for v, f in sampled.items():  # the full model's own policy, one sampler setting changed
        assert stage_key("policy", "small", configs=plans[v]) == stage_key(
            "policy", "small", configs=plans["full"])
        assert dict(variant_agent(v)) == {f: paper[f]}
    assert set(sampled.values()) == set(NOT_IN_PAPER_SAMPLING)


def test_an_execute_fraction_becomes_that_share_of_the_chunk(toy_policy):
    from leapbot_lite.evaluation.evaluate import read_policy_record
    from leapbot_lite.evaluation.reproduce import _agent_factory

    H = read_policy_record(toy_policy)["mot"]["horizon"]
    factory = _agent_factory(toy_policy, 0, (("execute_fraction", 0.5),))
    assert factory.execute == H // 2 and factory.temperature is None


def test_tables_put_full_budget_variants_beside_the_full_model(tmp_path):
    from leapbot_lite.evaluation import tables

    def res(k, n):
        return {"successes": k, "episodes": n, "success_rate": k / n, "ci95": [0.1, 0.9],
                "mean_length": 50.0, "failure_reasons": {}}

    r = {"scale": "small", "config": {"perturb_level": 0.5, "perturb_episodes": 20},
         "evaluations": {"full/clean": res(83, 100), "full_joint/clean": res(79, 100),
                         "expert/clean": res(100, 100), "full/clean-ablation-budget": res(44, 50),
                         "no_sigreg/clean": res(31, 50)}}
    main, abl = tables.main_table(r), tables.ablation_table(r)
    assert "79.0" in main and "joint denoising" in main and "83.0" in main
    assert "joint denoising" not in abl and "62.0" in abl and "88.0" in abl
    written = {p.name for p in tables.write_all(r, tmp_path)}
    assert {"main.md", "perturbation.md", "ablations.md"} <= written
    del r["evaluations"]["no_sigreg/clean"]
    assert "ablations.md" not in {p.name for p in tables.write_all(r, tmp_path / "b")}
    # a row merged from a record whose stages were retrained names the full model it compares with
    r["evaluations"].update({"rebuild/clean": res(93, 100), "rebuild/clean-ablation-budget":
                             res(46, 50), "base_jepa/clean": {**res(41, 50), "baseline": "rebuild"},
                             "parity/clean": {**res(92, 100), "baseline": "rebuild"}})
    main, abl = tables.main_table(r), tables.ablation_table(r)
    assert "cached = joint sampling); measured against `rebuild`, which gives 93.0" in main
    assert "measured against `rebuild`, which gives 92.0 [10, 90] (n=50) | 82.0" in abl


def test_training_seeds_are_summarised_on_the_same_episodes():
    from leapbot_lite.evaluation import tables

    def res(k, n=100, seeds=(1000000, 1000099)):
        return {"successes": k, "episodes": n, "success_rate": k / n, "ci95": [0.1, 0.9],
                "mean_length": 50.0, "failure_reasons": {}, "seeds": list(seeds)}

    ev = {"full/clean": res(83), "full_seed1/clean": res(61), "full_seed2/clean": res(72),
          "paper_faithful/clean": res(17), "paper_faithful_seed1/clean": res(5, n=50)}
    s = tables.seed_spread(ev, "full")
    assert s["seeds"] == 3 and s["rates"] == [83, 61, 72] and s["min"] == 61 and s["max"] == 83
    assert abs(s["mean"] - 72) < 1e-9
    assert tables.seed_spread(ev, "paper_faithful")["seeds"] == 1  # other episodes: left out
    main = tables.main_table({"scale": "small", "evaluations": ev})
    assert "the full model: 3 seeds, mean 72.0%, min 61%, max 83% (83, 61, 72)" in main
    assert "paper_faithful: " not in main
