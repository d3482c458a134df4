"""Episode playback: timeline, play/pause, picker, info, frustums, predicted tool paths, errors."""

import time

import mujoco
import numpy as np
import pytest

from leapbot_lite.config import ConfigError
from leapbot_lite.viewer.bench import synthetic_plan
from leapbot_lite.viewer.episodes import active_plan, normalize_plan
from leapbot_lite.viewer.player import EpisodeViewer
from tests.viewer_fixtures import synthetic_episode, toy_arm_model, toy_arm_signature, write_dataset

SIG = toy_arm_signature()


@pytest.fixture(scope="module")
def model():
    return toy_arm_model()


@pytest.fixture()
def dataset(tmp_path, model):
    return write_dataset(tmp_path / "demos", model, n=3, steps=20)


def _viewer(source, model, **kw):
    return EpisodeViewer(source, model=model, signature=SIG, **kw)


def test_dataset_picker_info_timeline_and_images(dataset, model):
    v = _viewer(dataset, model)
    try:
        assert len(v.picker.options) == 3 and v.episode == 0
        assert "put fruit 0 in the bowl" in v.info.content and "success" in v.info.content
        v.select_episode(1)
        assert v.episode == 1 and v.picker.value == v.source.labels[1]
        assert "failure (timeout)" in v.info.content
        assert v.slider.max == 19 and v.player.step == 0
        ep = v.source.load(1)
        v.set_step(12)
        assert v.player.step == 12 and v.slider.value == 12
        d = mujoco.MjData(model)
        d.qpos[:] = ep["qpos"][12]
        mujoco.mj_kinematics(model, d)
        link3 = model.body("link3").id
        np.testing.assert_allclose(v.player.scene.body_nodes[link3].position, d.xpos[link3],
                                   atol=1e-5)
        np.testing.assert_array_equal(v.images["wrist"].image, ep["wrist"][12])
        np.testing.assert_array_equal(v.player._frustums["third"].image, ep["third"][12])
        v.set_step(999)                     # clipped to the last step
        assert v.player.step == 19
        # the picker drives the episode (as a browser selection would)
        v.picker.value = v.source.labels[2]
        deadline = time.time() + 5
        while v.episode != 2 and time.time() < deadline:
            time.sleep(0.02)
        assert v.episode == 2
    finally:
        v.stop()


def test_frustums_follow_the_model_cameras(model):
    ep = synthetic_episode(model, steps=8)
    v = _viewer(ep, model)
    try:
        get = v.server.scene.get_handle_by_name
        assert get("/cameras/third") is not None and get("/cameras/wrist") is not None
        third0 = np.array(get("/cameras/third").position)
        wrist0 = np.array(get("/cameras/wrist").position)
        v.set_step(5)
        np.testing.assert_allclose(get("/cameras/third").position, third0)   # fixed camera
        assert np.linalg.norm(np.array(get("/cameras/wrist").position) - wrist0) > 1e-3
        cam = model.camera("wrist").id
        np.testing.assert_allclose(get("/cameras/wrist").position,
                                   v.player.scene.data.cam_xpos[cam])
        assert get("/cameras/wrist").aspect == pytest.approx(1.0)
    finally:
        v.stop()


def test_play_pause_and_speed(model):
    ep = synthetic_episode(model, steps=200)
    v = _viewer(ep, model).start()
    try:
        v.speed.value = "4x"                # 40 steps/s
        v.play()
        assert v.playing and v.play_button.label == "Pause"
        deadline = time.time() + 10
        while v.player.step < 5 and time.time() < deadline:
            time.sleep(0.05)
        v.pause()
        assert v.player.step >= 5 and not v.playing and v.play_button.label == "Play"
        time.sleep(0.3)
        stopped_at = v.player.step
        time.sleep(0.4)
        assert v.player.step == stopped_at
    finally:
        v.stop()


def test_predicted_tool_path_overlay_and_receding_horizon(model):
    ep = synthetic_episode(model, steps=24)
    plan = synthetic_plan(ep, every=4, horizon=8)  # decisions at 0, 4, ..., 20; R = 4 of H = 8
    v = _viewer(ep, model, predicted_tcp=plan)
    try:
        get = v.server.scene.get_handle_by_name
        nodes = [get(f"/overlay/plan/d{s:04d}") for s, _, _ in plan]
        assert all(n is not None for n in nodes)
        executed = get("/overlay/plan/d0004/executed")
        planned = get("/overlay/plan/d0004/planned")
        assert np.asarray(executed.points).shape == (3, 2, 3)    # R - 1 segments
        assert np.asarray(planned.points).shape == (4, 2, 3)     # H - R segments
        np.testing.assert_allclose(np.asarray(executed.points)[0, 0], plan[1][1][0], atol=1e-6)
        for t, k in ((0, 0), (3, 0), (4, 1), (7, 1), (23, 5)):
            v.set_step(t)
            assert [n.visible for n in nodes] == [i == k for i in range(len(nodes))], t
        v.plan_box.value = False            # hide the overlay from the GUI
        deadline = time.time() + 5
        while any(n.visible for n in nodes) and time.time() < deadline:
            time.sleep(0.02)
        assert not any(n.visible for n in nodes)
    finally:
        v.stop()


def test_plan_from_agent_info_and_plan_validation(model):
    ep = synthetic_episode(model, steps=10)
    path = np.asarray(ep["tcp"][:5], np.float64)
    ep["agent_info"] = [{"phase": "x"}] * 10
    ep["agent_info"][2] = {"predicted_tcp": path.tolist(), "executed": 3}
    plan = normalize_plan(None, 10, ep["agent_info"])
    assert [(s, p.shape, r) for s, p, r in plan] == [(2, (5, 3), 3)]
    assert active_plan([0, 4, 8], 3) == 0 and active_plan([2], 1) == -1
    with pytest.raises(ConfigError, match=r"predicted_tcp\[0\].positions"):
        normalize_plan([(0, np.zeros((4, 2)), 1)], 10)
    with pytest.raises(ConfigError, match=r"predicted_tcp\[0\].R"):
        normalize_plan([(0, np.zeros((4, 3)), 5)], 10)
    with pytest.raises(ConfigError, match=r"predicted_tcp\[1\].step"):
        normalize_plan([(0, np.zeros((4, 3)), 1), (10, np.zeros((4, 3)), 1)], 10)


def test_bad_inputs_are_clear_errors(tmp_path, model, dataset):
    with pytest.raises(ConfigError, match="does not exist"):
        _viewer(tmp_path / "nope.npz", model)
    bad = tmp_path / "corrupt.npz"
    bad.write_bytes(b"PK\x03\x04 this is not an episode")
    with pytest.raises(ConfigError, match="corrupt.npz"):
        _viewer(bad, model)
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes((dataset / "episode_000000.npz").read_bytes()[:500])
    with pytest.raises(ConfigError, match="truncated.npz"):
        _viewer(truncated, model)
    with pytest.raises(ConfigError, match="model_signature.*another model"):
        EpisodeViewer(dataset, model=model, signature="0123456789abcdef")
    ep = synthetic_episode(model, steps=5)
    ep["qpos"] = ep["qpos"][:, :4]
    with pytest.raises(ConfigError, match="qpos"):
        _viewer(ep, model)


def test_preencoded_frames_reach_the_image_fields(model):
    import io

    from PIL import Image

    from leapbot_lite.viewer.player import set_image

    ep = synthetic_episode(model, steps=6, image_size=32)
    ramp = np.linspace(0, 120, 32)[None, :, None] + np.zeros((32, 32, 3))
    for view in ("third", "wrist"):   # smooth frames (JPEG-friendly), each brighter by 25
        ep[view] = np.stack([ramp + 25 * t for t in range(6)]).astype(np.uint8)
    v = _viewer(ep, model)
    try:
        v.set_step(4)
        for handle, field in ((v.player._frustums["wrist"], "_image_data"),
                              (v.images["third"], "_data")):
            view = "wrist" if field == "_image_data" else "third"
            data = getattr(handle, field)
            assert data == v.player.jpegs[view][4]
            decoded = np.asarray(Image.open(io.BytesIO(data)).convert("RGB"), np.float64)
            assert decoded.shape == ep[view][4].shape
            err = np.abs(decoded - ep[view][4]).mean()      # frame 4, not a neighbour
            assert err < 3 and np.abs(decoded - ep[view][3]).mean() > 15
        # the public-setter fallback (no jpeg given) also shows the frame
        h = v.player._frustums["third"]
        set_image(h, ep["third"][2])
        np.testing.assert_array_equal(h.image, ep["third"][2])
        assert h._image_data != v.player.jpegs["third"][4]
    finally:
        v.stop()
