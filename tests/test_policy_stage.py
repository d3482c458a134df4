"""Stage 'policy' on a (fake-encoder) latent dataset: trains, every loss term drops, resumes
bit-identically from a checkpoint, held-out MSE reported, artifact reloads via load_policy."""

import json
import shutil

import pytest
import torch
from safetensors.torch import load_file

from leapbot_lite.config import ConfigError
from leapbot_lite.engine.pipeline import run_stage, stage_config
from leapbot_lite.policy.stages import load_policy
from test_policy_latents import FakeISAE, fake_object_positions, make_latents

STEPS = 30
OBJECT_TERMS = {"object", "object_fruit_m"}  # the presets' object loss (policy.objects)


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    """Tiny models on a shared 2-core box: intra-op threads only add contention."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="module", autouse=True)
def synthetic_objects():
    """The synthetic demos have no UR5 objects: the presets' object targets come from a fake."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr("leapbot_lite.policy.latents.object_positions", fake_object_positions)
        yield


@pytest.fixture(scope="module")
def latents(tmp_path_factory):
    return make_latents(tmp_path_factory.mktemp("policy_stage"), n=6, horizon=8, future_k=8)


def train(latents, out, overrides=None, steps=STEPS, resume=True):
    ov = {"heldout_episodes": 2, "heldout_windows": 16, "train.batch_size": 16,
          "train.ckpt_every": 10, "euler_steps": 3, **(overrides or {})}
    return run_stage("policy", "toy", out, {"latents": latents}, ov, steps=steps, resume=resume,
                     progress=False)


@pytest.fixture(scope="module")
def trained(latents, tmp_path_factory):
    out = tmp_path_factory.mktemp("trained") / "p"
    return out, train(latents, out)


def test_policy_trains_every_loss_term_drops_and_reloads(trained):
    out, s = trained
    assert s["steps"] == STEPS and s["variant"] == "semantic+world+future"
    assert set(s["losses"]) == {"action", "semantic", "future", "total"} | OBJECT_TERMS
    for k, v in s["losses"].items():
        if k != "object_fruit_m":  # a median error, not a loss term
            assert v < s["initial_losses"][k], (k, v, s["initial_losses"][k])
    assert s["heldout_action_mse"] > 0 and s["heldout_windows"] == 16
    assert s["train_episodes"] == 4 and s["heldout_episodes"] == 2
    done = json.loads((out / "done.json").read_text())
    assert done["summary"]["losses"] == s["losses"]
    model = load_policy(out)
    rec = model.record
    assert rec["latents"]["sources"]["encoder"]["path"].endswith("jepa-lora-abc")
    z = torch.zeros(2, 1, 4, 4, 3)
    chunk = model.predict_chunk(z, torch.zeros(7), rec["latents"]["instructions"][0], steps=2)
    assert chunk.shape == (8, 7) and torch.isfinite(chunk).all()
    # normalisers are stored with the weights and in policy.json
    assert torch.equal(model.action_norm.mean,
                       torch.tensor(rec["normalizers"]["action"]["mean"], dtype=torch.float32))


def test_policy_resumes_bit_identically(latents, trained, tmp_path):
    full, _ = trained
    part = tmp_path / "part"
    shutil.copytree(full, part)
    # a run killed after the step-20 checkpoint: no final weights, no step-30 checkpoint
    (part / "model.safetensors").unlink()
    (part / "done.json").unlink()
    ckpts = sorted((part / "checkpoints").iterdir())
    shutil.rmtree(ckpts[-1])
    s = train(latents, part)
    a, b = load_file(str(full / "model.safetensors")), load_file(str(part / "model.safetensors"))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert s["steps"] == STEPS


def test_no_semantic_variant_and_cli_style_overrides(latents, tmp_path):
    s = train(latents, tmp_path / "ns", {"use_semantic": "false", "lambda_s": "0.5"}, steps=4)
    assert s["variant"] == "no-semantic"
    assert set(s["losses"]) == {"action", "total"} | OBJECT_TERMS
    cfg = stage_config("policy", "toy", lambda_f="0", **{"mot.mask_variant": "parity"})
    assert cfg.mot.mask_variant == "parity" and cfg.lambda_f == 0.0
    with pytest.raises(ConfigError, match="lambda_x"):
        stage_config("policy", "toy", lambda_x=1)
    with pytest.raises(ConfigError, match="heldout_episodes"):
        train(latents, tmp_path / "bad", {"heldout_episodes": 6}, steps=2)


def test_notebook_analysis_helpers(trained):
    from leapbot_lite.policy import analysis

    out, s = trained
    curves = analysis.read_curves(out)
    assert {"action", "semantic", "future", "total", "eval/action"} <= set(curves)
    assert curves["action"][-1][0] == STEPS
    model = load_policy(out)
    held = analysis.heldout_dataset(model)
    assert held.episodes == model.record["split"]["heldout"] and len(held.episodes) == 2
    ch = analysis.heldout_chunks(model, held, n=3)
    assert ch["pred"].shape == ch["expert"].shape == (3, 8, 7)
    fut = analysis.imagined_future(model, held, n=2)
    assert fut["z_hat"].shape == fut["z_fut"].shape == (2, 2, 1, 4, 4, 3)
    # rescaled to the current observation's per-token statistics
    assert torch.allclose(fut["z_hat"].mean(-1), fut["z_obs"].mean(-1), atol=1e-4)
    imgs = analysis.token_pca_images(FakeISAE(), [fut["z_obs"][0, 0], fut["z_hat"][0, 0]], (1, 4, 4))
    assert imgs[0].shape == (4, 4, 3) and 0 <= float(imgs[0].min()) <= float(imgs[0].max()) <= 1
    err = analysis.future_head_error(model, held, n=4)
    b = analysis.spaced_batch(held, 4)
    ln = lambda x: torch.nn.functional.layer_norm(x, x.shape[-1:])  # noqa: E731
    assert err["windows"] == 4 and err["head"] > 0
    assert err["copy"] == pytest.approx(float(torch.nn.functional.smooth_l1_loss(
        ln(b["z_obs"]), ln(b["z_fut"]))))
    now, later = analysis.frames_for(held, fut["episode"][0], fut["step"][0])
    assert now.shape == later.shape == (8, 8, 3)


def test_compare_table_from_artifacts(trained, tmp_path):
    from experiments import policy_compare as compare

    out, s = trained
    res = compare.run("toy", dirs=[out, out])
    r0, r1 = res["rows"]
    # recomputed from the weights with the stage's own function and seed: same number
    assert r0["heldout_action_mse"] == pytest.approx(s["heldout_action_mse"], rel=1e-5)
    assert r0["heldout_action_mse"] == r1["heldout_action_mse"] and res["full_lower"] is False
    md = compare.to_markdown(res)
    assert "--policies" in md and "NOT lower" in md and md.count("\n|") >= 4


def test_observation_sensitivity_reports_spreads_and_swaps(trained):
    from experiments.diagnose import observation_sensitivity

    out, _ = trained
    s = observation_sensitivity(out, episodes=4)
    assert s["episodes"] == 4
    keys = ("expert_spread_rad", "policy_spread_rad", "change_swapped_observation_rad",
            "change_swapped_instruction_rad", "error_to_expert_rad")
    assert all(s[k] >= 0 and s[k] == s[k] for k in keys)
    assert s["expert_spread_rad"] > 0 and s["expert_change_between_episodes_rad"] > 0


def test_memorization_check_trains_on_few_episodes_and_reports(latents, tmp_path):
    from experiments.diagnose import memorization_check, write_report

    m = memorization_check(latents, tmp_path / "mem", scale="toy", episodes=3, steps=8)
    assert m["train_episodes"] == 3 and m["steps"] == 8 and m["episodes"] == 3
    assert json.loads((tmp_path / "mem" / "policy.json").read_text())["split"]["train"] == [0, 1, 2]
    _, md = write_report({"command": "x", "memorization": m}, tmp_path / "rep")
    assert "trained on few episodes" in md.read_text() and "3 episodes, 8 steps" in md.read_text()
    with pytest.raises(ConfigError, match="episodes"):
        memorization_check(latents, tmp_path / "m2", scale="toy", episodes=5, steps=2)


def test_training_seeds_are_the_demos_scene_seeds_not_indices(latents):
    from experiments.diagnose import training_seeds

    # make_demos writes seeds 1..6 (generate_demos(seed=1)); directory indices are 0..5
    assert training_seeds(latents, 3) == [1, 2, 3]


def test_diagnose_cli_memorize_steps_reach_the_check(trained, tmp_path, capsys):
    from experiments.diagnose import main

    out, _ = trained
    assert main(["--scale", "toy", "--policy", str(out), "--no-probe", "--memorize", "3",
                 "--memorize-steps", "5", "--out", str(tmp_path / "rep")]) == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert json.loads(line)["memorization"]["steps"] == 5
    assert "3 episodes, 5 steps" in (tmp_path / "rep.md").read_text()


def test_early_window_repetition_reaches_the_sampler(latents, tmp_path):
    """``--set early_steps=2 --set early_repeat=R`` (strings, as the CLI passes them) draws the
    early windows R times as often: the reported share follows r e / (r e + l) across R."""
    shares = {}
    for r in (3, 6):
        s = train(latents, tmp_path / f"r{r}", {"early_steps": "2", "early_repeat": str(r)},
                  steps=2)
        shares[r] = s["early_share"]
    ratio = shares[3] / (3 * (1 - shares[3]))  # e / l
    assert 0 < shares[3] < shares[6] < 1
    assert shares[6] == pytest.approx(6 * ratio / (6 * ratio + 1), abs=1e-3)
    plain = train(latents, tmp_path / "plain", {"early_steps": "2", "early_repeat": "1"}, steps=2)
    assert "early_share" not in plain


def test_object_loss_trains_the_head_and_the_policy_reloads(latents, tmp_path):
    """``lambda_obj > 0``: the dataset gets object targets (the module's fake positions), the
    object term is trained (it drops), held-out windows report it too, and the reloaded policy
    samples without targets."""
    out = tmp_path / "obj"
    s = train(latents, out, {"lambda_obj": "1.0"}, steps=STEPS)
    assert set(s["losses"]) == {"action", "semantic", "future", "object", "object_fruit_m",
                                "total"}
    assert s["losses"]["object"] < 0.5 * s["initial_losses"]["object"], s
    assert "object" in s["heldout_losses"]
    # the object head at t = 1 on each held-out episode's first window (policy.objects)
    assert s["first_frame_windows"] >= 1 and 0 <= s["first_frame_fruit_m"] < 10, s
    model = load_policy(out)
    assert model.obj_head is not None
    z = torch.zeros(2, 1, 4, 4, 3)
    text = model.record["latents"]["instructions"][0]
    assert torch.isfinite(model.predict_chunk(z, torch.zeros(7), text, steps=2)).all()
    from leapbot_lite.policy.latents import LatentDataset

    batch = {k: v[None] for k, v in LatentDataset(latents)[0].items()}
    with pytest.raises(ConfigError, match="obj_xy"):
        model.loss(batch)


def test_object_loss_at_t1_trains_the_first_frame_readout(latents, tmp_path):
    """``obj_t1_windows > 0``: the step-0 windows' object loss read at flow time t = 1 is a term
    of its own, and it falls; the option needs the object head (``lambda_obj > 0``)."""
    s = train(latents, tmp_path / "t1", {"obj_t1_windows": "4", "early_steps": "1",
                                         "early_repeat": "8"}, steps=STEPS)
    assert {"object_t1", "object_t1_fruit_m"} <= set(s["losses"]), s["losses"]
    assert s["losses"]["object_t1"] < s["initial_losses"]["object_t1"], s
    with pytest.raises(ConfigError, match="obj_t1_windows"):
        train(latents, tmp_path / "bad", {"lambda_obj": "0", "obj_t1_windows": "4"}, steps=1)
    assert not (tmp_path / "bad").exists()


def test_alternative_instructions_ask_the_same_scene_for_other_objects(latents, tmp_path):
    """``attach_objects(alternatives=J)``: each step-0 window gets J other instructions and
    their objects' positions in its own scene (here the fake's function of step and
    instruction); later windows repeat their own. Training with them reports the t = 1 term."""
    from leapbot_lite.policy.latents import LatentDataset

    ds = LatentDataset(latents).attach_objects(alternatives=2, seed=5)
    first = torch.nonzero(ds.w["step"] == 0).flatten()
    later = torch.nonzero(ds.w["step"] > 0).flatten()
    own, alt = ds.w["instruction_id"], ds.w["alt_id"]
    assert len(first) >= 2 and (alt[first] != own[first, None]).all()
    assert (alt[later] == own[later, None]).all()
    i = int(first[1])
    item = ds[i]
    for j in range(2):
        u = alt[i, j]
        want = fake_object_positions(None, ds.w["episode"][i:i + 1], ds.w["step"][i:i + 1],
                                     u[None], ds.meta["instructions"])[0]
        assert torch.equal(item["alt_obj_xy"][j], want)
        assert torch.equal(item["alt_text"][j], ds.text[u])
    again = LatentDataset(latents).attach_objects(alternatives=2, seed=5)
    assert torch.equal(again.w["alt_id"], alt)  # drawn once, from the seed
    s = train(latents, tmp_path / "alt", {"obj_t1_windows": "4", "obj_t1_alternatives": "2",
                                          "early_steps": "1", "early_repeat": "8"}, steps=STEPS)
    assert s["losses"]["object_t1"] < s["initial_losses"]["object_t1"], s
    with pytest.raises(ConfigError, match="obj_t1_alternatives"):
        train(latents, tmp_path / "bad", {"obj_t1_alternatives": "2"}, steps=1)


@pytest.mark.parametrize("damage", ["not json", "unknown field", "not an object"])
def test_a_damaged_policy_record_is_refused_naming_the_file(trained, tmp_path, damage):
    from leapbot_lite.policy.stages import POLICY_FILE

    out = tmp_path / "copy"
    shutil.copytree(trained[0], out)
    path = out / POLICY_FILE
    rec = json.loads(path.read_text())
    if damage == "not json":
        path.write_text(path.read_text()[:-7])
    elif damage == "unknown field":
        rec["policy"]["abs_pos"] = False  # a field this version of PolicyConfig does not have
        path.write_text(json.dumps(rec))
    else:
        path.write_text("[1, 2]")
    with pytest.raises(ConfigError, match=POLICY_FILE) as e:
        load_policy(out)
    assert "\n" not in str(e.value)


def test_raw_visual_variant_trains_on_the_demos_frames_and_reloads(latents, tmp_path):
    s = train(latents, tmp_path / "rv", {"use_semantic": "false", "raw_visual": "8"}, steps=4)
    assert s["variant"] == "no-semantic"
    model = load_policy(tmp_path / "rv")
    assert model.visual is not None and model.visual.pos.shape[1] == 2  # one 8 px patch per view
    z = torch.zeros(2, 1, 4, 4, 3)
    pix = torch.zeros(2, 8, 8, 3, dtype=torch.uint8)
    g = lambda: torch.Generator().manual_seed(0)  # noqa: E731
    a = model.predict_chunk(z, torch.zeros(7), "pick the red apple", generator=g(), pixels=pix)
    b = model.predict_chunk(z, torch.zeros(7), "pick the red apple", generator=g(),
                            pixels=pix + 200)
    assert a.shape == (8, 7) and not torch.allclose(a, b)
