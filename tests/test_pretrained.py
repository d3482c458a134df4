"""Shipped-weights bundles: export a policy's inference path, verify every checksum, and run
the bundle exactly as the artifact it came from; tampered or escaping bundles are refused."""

import json

import pytest

from leapbot_lite import cli
from leapbot_lite.config import ConfigError
from leapbot_lite.evaluation.evaluate import evaluate, policy_world


@pytest.fixture(scope="module")
def bundle(toy_policy, tmp_path_factory):
    out = tmp_path_factory.mktemp("bundles") / "toy"
    assert cli.main(["export-pretrained", "--checkpoint", toy_policy, "--out", str(out)]) == 0
    return out


@pytest.mark.slow
def test_a_bundle_runs_the_same_episodes_as_its_policy(toy_policy, bundle):
    from leapbot_lite.evaluation.workers import AgentFactory
    from leapbot_lite.pretrained import policy_of, verify_bundle

    man = verify_bundle(bundle)
    assert set(man["files"]) == {"encoder/encoder.json", "encoder/encoder.safetensors",
                                 "isae/isae_config.json", "isae/model.safetensors",
                                 "policy/policy.json", "policy/model.safetensors",
                                 "policy/metrics.jsonl", "policy/summary.json"}
    assert man["bytes"] == sum(p.stat().st_size for p in bundle.rglob("*")
                               if p.is_file() and p.name != "manifest.json")
    assert "export-pretrained" in man["command"] or man["command"] == ""
    pol = policy_of(bundle)
    assert policy_world(pol) == policy_world(toy_policy)
    from leapbot_lite.policy.stages import training_summary

    assert training_summary(pol) == training_summary(toy_policy)  # summary.json == done.json's
    ours = evaluate(AgentFactory(str(pol)), policy_world(pol), episodes=2, progress_bar=False)
    theirs = evaluate(AgentFactory(toy_policy), policy_world(toy_policy), episodes=2,
                      progress_bar=False)
    assert ours["per_episode"] == theirs["per_episode"]


@pytest.mark.slow
def test_eval_pretrained_by_name_and_refusals(bundle, tmp_path, monkeypatch, capsys):
    import shutil

    from leapbot_lite import pretrained

    monkeypatch.setattr(pretrained, "repo_root", lambda: bundle.parent.parent)
    (bundle.parent.parent / "pretrained").mkdir(exist_ok=True)
    shutil.copytree(bundle, bundle.parent.parent / "pretrained" / "toy", dirs_exist_ok=True)
    assert cli.main(["eval", "--pretrained", "toy", "--episodes", "1", "--workers", "1",
                     "--json"]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["episodes"] == 1
    # exactly one of --checkpoint / --pretrained; names only
    assert cli.main(["eval", "--episodes", "1"]) == 2
    assert "exactly one" in capsys.readouterr().err
    assert cli.main(["eval", "--pretrained", "../x", "--episodes", "1"]) == 2
    assert "plain name" in capsys.readouterr().err

    bad = tmp_path / "bad"
    shutil.copytree(bundle, bad)
    data = bytearray((bad / "policy" / "model.safetensors").read_bytes())
    data[-1] ^= 1
    (bad / "policy" / "model.safetensors").write_bytes(bytes(data))
    with pytest.raises(ConfigError, match="model.safetensors: sha256"):
        pretrained.verify_bundle(bad)

    esc = tmp_path / "escape"
    shutil.copytree(bundle, esc)
    rec = json.loads((esc / "policy" / "policy.json").read_text())
    rec["latents"]["sources"]["isae"]["path"] = "../../elsewhere"
    (esc / "policy" / "policy.json").write_text(json.dumps(rec))
    from leapbot_lite.policy.stages import policy_source

    with pytest.raises(ConfigError, match="inside the policy's bundle"):
        policy_source(esc / "policy", rec, "isae")
    with pytest.raises(ConfigError, match="policy.json: sha256"):
        pretrained.verify_bundle(esc)
    # a refused export writes nothing
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("x")
    assert cli.main(["export-pretrained", "--checkpoint", str(bundle / "policy"), "--out",
                     str(tmp_path / "full")]) == 2
    assert [p.name for p in (tmp_path / "full").iterdir()] == ["x"]


@pytest.mark.slow
def test_a_bundle_can_ship_the_latent_decoder_of_its_latents(toy_policy, tmp_path):
    import os
    import subprocess
    import sys
    from pathlib import Path

    import torch

    from leapbot_lite.policy.decoder import decode_images, load_decoder
    from leapbot_lite.pretrained import decoder_of

    env = dict(os.environ, LEAPBOT_ARTIFACTS=str(Path(toy_policy).parent.parent))
    dec = subprocess.run([sys.executable, "-c", "from leapbot_lite.engine.pipeline import "
                          "ensure; print(ensure('decoder', 'toy', progress=False))"], env=env,
                         check=True, capture_output=True, text=True,
                         timeout=600).stdout.strip().splitlines()[-1]
    out = tmp_path / "with-decoder"
    assert cli.main(["export-pretrained", "--checkpoint", toy_policy, "--out", str(out),
                     "--decoder", dec]) == 0
    d = decoder_of(out)
    assert d == out / "decoder"
    model = load_decoder(d)
    z = torch.zeros(1, *model.cfg.grid, model.cfg.d_z)
    assert decode_images(model, z).shape[-3:] == (model.cfg.image_size, model.cfg.image_size, 3)
    # a decoder of other latents is refused, and nothing is written
    wrong = tmp_path / "wrong"
    import shutil

    shutil.copytree(dec, wrong)
    rec = json.loads((wrong / "done.json").read_text())
    rec["deps"]["latents"] = str(tmp_path / "elsewhere")
    (wrong / "done.json").write_text(json.dumps(rec))
    assert cli.main(["export-pretrained", "--checkpoint", toy_policy, "--out",
                     str(tmp_path / "refused"), "--decoder", str(wrong)]) == 2
    assert not (tmp_path / "refused").exists()


def test_the_shipped_small_weights_still_solve_the_task():
    """A regression guard for the world, the agent and the model code: the shipped small bundle
    (every checksum verified) succeeds in at least 14 of the first 20 held-out seeds (19/20
    when it was exported, 83/100 on the README's 100)."""
    from leapbot_lite.evaluation.workers import AgentFactory
    from leapbot_lite.pretrained import bundle_dir, policy_of, verify_bundle

    path = bundle_dir("small")
    man = verify_bundle(path)
    assert man["bytes"] <= 50e6
    assert man["results"]["full/clean"]["successes"] == 83
    pol = policy_of(path)
    ev = evaluate(AgentFactory(str(pol)), policy_world(pol), episodes=20, seed=0,
                  progress_bar=False)
    assert ev["seeds"] == man["results"]["full/clean"]["seeds"][:1] + [1000019]
    assert ev["successes"] >= 14, ev["failure_reasons"]


def test_fresh_heldout_windows_of_the_shipped_policy(tmp_path):
    """What notebook 04 studies with the shipped weights: new held-out episodes recorded in the
    bundle's world and encoded by its own JEPA and ISAE; the policy's sampled chunks follow the
    expert's far better than holding the arm still."""
    from leapbot_lite.policy import analysis
    from leapbot_lite.policy.stages import load_policy
    from leapbot_lite.pretrained import bundle_dir, policy_of

    pol = policy_of(bundle_dir("small"))
    lat = analysis.fresh_heldout(pol, tmp_path, episodes=2)
    model = load_policy(pol)
    ds = analysis.heldout_dataset(model, lat)
    assert ds.meta["n_episodes"] == 2 and ds.meta["config"]["obs_clip"] == "history"
    assert analysis.fresh_heldout(pol, tmp_path, episodes=2) == lat  # resumed, not rebuilt
    ch = analysis.heldout_chunks(model, ds, n=8)
    b = analysis.spaced_batch(ds, 8, full_chunks=True)
    m = ch["mask"][..., None].float()
    err = (((ch["pred"] - ch["expert"]) ** 2 * m)[..., :6].sum() / m.sum()).item()
    hold = (((b["proprio"][:, None, :6] - ch["expert"][..., :6]) ** 2 * m).sum() / m.sum()).item()
    assert err < 0.1 * hold, (err, hold)
    now, later = analysis.frames_for(ds, ch["episode"][0], ch["step"][0])
    assert now.shape == later.shape and now.dtype.name == "uint8"
    # the first frame alone (the object head at t = 1) places each new scene's named fruit
    from leapbot_lite.policy.objects import first_frame_error

    ff = first_frame_error(model, ds.attach_objects())
    assert ff["first_frame_windows"] == 2 and ff["first_frame_fruit_m"] < 0.04, ff
