"""``leapbot play``: instructions, the session's steps and saves, the server's requests and
messages, moving the fruit, argument checks, and Ctrl-C keeping the saved episodes.

The scripted expert stands in for the policy here (same agent protocol, no training); the
toy policy runs in ``test_viewer_play_browser.py``.
"""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from leapbot_lite import cli
from leapbot_lite.config import ConfigError


@pytest.fixture(scope="module")
def env():
    from leapbot_lite.sim import WorldConfig, make_env

    return make_env(WorldConfig.preset("toy"))


def _expert_session(env, saver=None):
    from leapbot_lite.sim import Expert
    from leapbot_lite.viewer.play import PlaySession

    return PlaySession(env, Expert(env), saver=saver)


def test_read_instruction_refuses_unknown_fruit_and_empty():
    from leapbot_lite.viewer.play import read_instruction

    fruits, conts = ("banana", "apple"), ("blue bowl", "plate")
    seen = {"put", "the", "banana", "apple", "in", "on", "blue", "bowl", "plate"}
    assert read_instruction("Put the apple on the plate", fruits, conts, seen) == \
        ("apple", "plate", [])
    assert read_instruction("kindly put the banana in the blue bowl", fruits, conts, seen)[2] \
        == ["kindly"]
    for bad, word in (("", "instruction"), ("   ", "instruction"),
                      ("put the mango in the plate", "mango"),
                      ("put the apple somewhere", "container")):
        with pytest.raises(ConfigError, match=word):
            read_instruction(bad, fruits, conts, seen)


def test_session_plays_a_typed_task_and_saves_a_viewable_rollout(env, tmp_path):
    from leapbot_lite.data.episodes import read_manifest
    from leapbot_lite.viewer.episodes import EpisodeSource
    from leapbot_lite.viewer.play import RolloutSaver
    from leapbot_lite.viewer.record import record_episode

    saver = RolloutSaver(tmp_path / "play", env.model_signature())
    s = _expert_session(env, saver)
    s.reset(3, "put the apple on the plate", {})
    assert (env.fruit, env.container) == ("apple", "plate") and s.notes == []
    while not s.done:
        s.step()
    assert s.result["success"], s.result               # the expert follows the typed task
    manifest = read_manifest(tmp_path / "play")
    assert manifest["generator"]["kind"] == "play" and len(manifest["episodes"]) == 1
    ep = EpisodeSource(tmp_path / "play").load(0)
    assert len(ep["qpos"]) == s.t == manifest["episodes"][0]["steps"]
    assert ep["meta"]["instruction"] == "put the apple on the plate"
    html = record_episode(tmp_path / "play", tmp_path / "ep.html")
    assert html.is_file()
    again = RolloutSaver(tmp_path / "play", env.model_signature())   # appends after episode 0
    s.saver = again
    s.reset(4, "put the banana in the basket", {})
    while not s.done:
        s.step()
    assert [e["index"] for e in read_manifest(tmp_path / "play")["episodes"]] == [0, 1]


def test_move_fruit_to_a_slot_swaps_and_nudges(env):
    from leapbot_lite.sim.layout import FRUIT_SLOT_Y, FRUIT_SLOTS_X

    s = _expert_session(env)
    s.reset(0, None, {})
    pos = {f: env.object_pose(f)[0][:2] for f in env.cfg.fruits}
    s.move_fruit(slot=2)
    assert np.allclose(env.object_pose(env.fruit)[0][:2], (FRUIT_SLOTS_X[2], FRUIT_SLOT_Y),
                       atol=1e-3)
    swapped = [f for f in pos if f != env.fruit and
               np.linalg.norm(env.object_pose(f)[0][:2] - pos[env.fruit]) < 1e-3]
    assert len(swapped) <= 1
    before = env.object_pose(env.fruit)[0][:2]
    s.move_fruit(nudge=(0.02, 0.0))
    assert np.allclose(env.object_pose(env.fruit)[0][:2] - before, (0.02, 0.0), atol=1e-3)


def test_server_shows_refusals_and_perturbations(env):
    from leapbot_lite.sim import Expert
    from leapbot_lite.viewer.play import PlayServer

    play = PlayServer(env, Expert(env), seed=0)
    try:
        play._do_requests()                            # the first episode
        before = np.array(play.player.ep["third"][-1])
        play.request(lambda: play.reset(0, "put the mango in the basket", run=True))
        play.request(lambda: play.reset(0, "", run=True))
        play._do_requests()
        assert "Not started" in play.message.content and "instruction" in play.message.content
        assert not play.running and play.session.t == 0
        play.severity.value = 1.0                      # a server-side set: no request
        play.request(lambda: play.reset(0, play.text.value))
        play._do_requests()
        after = np.array(play.player.ep["third"][-1])
        assert env.perturb == {"lighting": 1.0}
        assert np.abs(after.astype(int) - before).mean() > 2   # the camera image changed
        play.set_running(True)
        play.run_loop(max_steps=3, paced=True)
        assert play.session.t == 3 and play.stats["steps"] == 3
        assert "Outcome:** running" in play.status.content and "steps late" in play.rate.content
    finally:
        play.stop()


@pytest.mark.parametrize("argv, field", [
    (["--port", "70000"], "--port"),
    (["--host", "no-such-host.invalid"], "--host"),
    (["--checkpoint", "/nonexistent/policy"], "--checkpoint"),
    (["--seed", "-1"], "--seed"),
    (["--scale", "huge"], "scale"),
])
def test_cli_refuses_bad_values(argv, field, capsys, tmp_path, monkeypatch):
    monkeypatch.setenv("LEAPBOT_ARTIFACTS", str(tmp_path / "art"))
    assert cli.main(["play", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and field in err and "Traceback" not in err
    assert not (tmp_path / "art").exists()              # nothing built, nothing written


def test_cli_refuses_a_save_dir_of_other_files(capsys, tmp_path):
    (tmp_path / "other.txt").write_text("x")
    assert cli.main(["play", "--checkpoint", "expert", "--save", str(tmp_path)]) == 2
    assert "--save" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["other.txt"]


def test_ctrl_c_keeps_the_saved_episodes(tmp_path):
    from leapbot_lite.data.episodes import read_manifest

    out = tmp_path / "played"
    log = open(tmp_path / "stderr.log", "w")  # a file, not a pipe: a full pipe would block it
    proc = subprocess.Popen(
        [sys.executable, "-m", "leapbot_lite.cli", "play", "--checkpoint", "expert",
         "--save", str(out), "--autoplay", "--json"],
        stdout=subprocess.PIPE, stderr=log, text=True,
        env=dict(os.environ, LEAPBOT_SCALE="toy"),
        # a shell's background job ignores SIGINT and its children inherit that: restore the
        # default so the child sees Ctrl-C as a user at a terminal would
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        info = json.loads(proc.stdout.readline())
        assert info["url"].startswith("http://127.0.0.1:")
        deadline = time.time() + 90
        while not (out / "manifest.json").exists() and time.time() < deadline:
            time.sleep(0.2)
        assert (out / "manifest.json").exists()
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(timeout=60)
        assert rc == 0, (tmp_path / "stderr.log").read_text()[-3000:]
    finally:
        if proc.poll() is None:
            proc.kill()
        log.close()
    assert len(read_manifest(out)["episodes"]) == 1
    assert not [p for p in out.iterdir() if p.name.endswith(".tmp")]
    assert cli.main(["view", str(out), "--record", str(tmp_path / "ep.html")]) == 0


def test_the_shipped_policy_shows_what_its_anchor_imagines():
    """``leapbot play --pretrained small``: the bundle's latent decoder draws the future head's
    latents of every new chunk beside the cameras (an image per view, not blank)."""
    import argparse

    from leapbot_lite.pretrained import bundle_dir, decoder_beside, policy_of
    from leapbot_lite.viewer.cli_play import make_server

    pol = policy_of(bundle_dir("small"))
    assert decoder_beside(pol) == bundle_dir("small").resolve() / "decoder"
    ns = argparse.Namespace(checkpoint=str(pol), scale="small", host="127.0.0.1", port=0,
                            seed=0, save=None)
    play = make_server(ns)
    try:
        play._do_requests()
        assert set(play.imagined) == {"third", "wrist"}
        assert all(np.asarray(h.image).std() == 0 for h in play.imagined.values())  # blank
        assert play.session.agent.imagined_future() is None        # before the first chunk
        play.control_step()                                   # the first chunk
        for h in play.imagined.values():
            img = np.asarray(h.image)
            assert img.ndim == 3 and img.shape[-1] == 3 and img.std() > 5
        z = play.session.agent.imagined_future()
        assert z.ndim == 5 and z.shape[0] == 2   # (v, t', h, w, d_z)
    finally:
        play.stop()
    assert decoder_beside(bundle_dir("small") / "isae") is None
