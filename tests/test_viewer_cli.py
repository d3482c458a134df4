"""``leapbot view``: record, serve (URL, port 0, host warning), clear errors for bad input."""

import json

import pytest

from leapbot_lite import cli
from leapbot_lite.data.episodes import write_episode
from leapbot_lite.viewer import cli_view
from tests.viewer_fixtures import synthetic_episode, toy_arm_model, write_world_episode


@pytest.fixture(scope="module")
def world_episode(tmp_path_factory):
    """A 5-step expert episode of the real world (leapbot_lite.sim), written to disk."""
    path = tmp_path_factory.mktemp("view") / "episode_000000.npz"
    write_world_episode(path, steps=5)
    return path


def test_record_writes_html_and_viser(world_episode, tmp_path, capsys):
    out = tmp_path / "ep.html"
    assert cli.main(["view", str(world_episode), "--record", str(out), "--json"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    info = json.loads(lines[-1])
    assert info["html"] == str(out) and out.is_file()
    assert (tmp_path / "ep.viser").stat().st_size == info["viser_bytes"] > 1000


def test_serve_prints_url_on_a_free_port(world_episode, capsys, monkeypatch):
    from leapbot_lite.viewer.player import EpisodeViewer

    seen = {}

    def fake_serve(self):                     # return at once instead of blocking
        seen["port"], seen["host"] = self.port, self.server.get_host()
        self.stop()

    monkeypatch.setattr(EpisodeViewer, "serve", fake_serve)
    assert cli.main(["view", str(world_episode), "--port", "0"]) == 0
    captured = capsys.readouterr()
    assert f"http://127.0.0.1:{seen['port']}" in captured.out and seen["port"] > 0
    assert seen["host"] == "127.0.0.1" and "warning" not in captured.err


def test_non_loopback_host_warns(world_episode, capsys, monkeypatch):
    calls = {}

    class FakeViewer:                          # never bind a public interface in a test
        def __init__(self, path, host, port, episode):
            calls.update(host=host, port=port)
            self.port, self.url, self.source = 8080, "http://0.0.0.0:8080", [0]

        def serve(self):
            calls["served"] = True

    import leapbot_lite.viewer.player as player

    monkeypatch.setattr(player, "EpisodeViewer", FakeViewer)
    monkeypatch.setattr(player, "check_bindable", lambda host, port, field: None)
    assert cli.main(["view", str(world_episode), "--host", "0.0.0.0", "--port", "8080"]) == 0
    err = capsys.readouterr().err
    assert "warning" in err and "0.0.0.0" in err and calls == {"host": "0.0.0.0", "port": 8080,
                                                              "served": True}
    assert cli_view.is_loopback("127.0.0.1") and cli_view.is_loopback("localhost")
    assert cli_view.is_loopback("::1") and not cli_view.is_loopback("192.168.1.4")


def test_bad_input_is_a_clear_error(tmp_path, capsys):
    missing = tmp_path / "missing.npz"
    assert cli.main(["view", str(missing)]) == 2
    assert "missing.npz" in capsys.readouterr().err
    corrupt = tmp_path / "corrupt.npz"
    corrupt.write_bytes(b"not a zip at all")
    assert cli.main(["view", str(corrupt), "--record", str(tmp_path / "x.html")]) == 2
    err = capsys.readouterr().err
    assert "corrupt.npz" in err and "error" in err
    # an episode of another model (the toy arm) against the world the viewer builds
    other = tmp_path / "other.npz"
    write_episode(other, synthetic_episode(toy_arm_model(), steps=3))
    assert cli.main(["view", str(other), "--record", str(tmp_path / "y.html")]) == 2
    err = capsys.readouterr().err
    assert "model_signature" in err and "another model" in err
    assert cli.main(["view", str(other), "--port", "70000"]) == 2
    assert "--port" in capsys.readouterr().err


def test_perturbed_camera_frustum_sits_where_the_images_were_taken():
    import numpy as np

    from leapbot_lite.sim import Expert, WorldConfig, make_env, rollout
    from leapbot_lite.viewer.player import EpisodeViewer

    env = make_env(WorldConfig.preset("toy"), perturb={"camera": 1.0})
    ep = rollout(env, Expert(env), seed=3, max_steps=3)
    cam = env.model.camera("third").id
    recorded_at = env.data.cam_xpos[cam].copy()
    nominal = make_env(WorldConfig.preset("toy"))
    nominal.reset(3, images=False)
    assert np.linalg.norm(recorded_at - nominal.data.cam_xpos[cam]) > 1e-3  # it did move
    v = EpisodeViewer(ep)
    try:
        frustum = v.server.scene.get_handle_by_name("/cameras/third")
        np.testing.assert_allclose(frustum.position, recorded_at, atol=1e-6)
        assert v.player.scene.camera_fovy(cam) == np.deg2rad(env.model.cam_fovy[cam])
    finally:
        v.stop()


def test_the_host_is_checked_before_a_server_starts():
    """A host that cannot be bound is one clear error (viser would retry it forever); a busy
    port is not an error (the server moves to a free one)."""
    import socket

    from leapbot_lite.config import ConfigError
    from leapbot_lite.viewer.player import check_bindable

    check_bindable("127.0.0.1", 0)
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        check_bindable("127.0.0.1", busy.getsockname()[1])
    for host in ("999.1.1.1", "no-such-host.invalid", "8.8.8.8"):
        with pytest.raises(ConfigError, match=rf"--host: .*{host}"):
            check_bindable(host, 0, field="--host")
