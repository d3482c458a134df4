"""MuJoCo -> viser scene: geom types, colours, one node per body, poses from qpos."""

import mujoco
import numpy as np
import pytest
import viser

from leapbot_lite.config import ConfigError
from leapbot_lite.viewer.scene import MujocoScene, capsule_mesh, geom_rgba, node_name
from tests.viewer_fixtures import synthetic_episode, toy_arm_model


@pytest.fixture()
def server():
    s = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield s
    s.stop()


def test_every_geom_type_becomes_its_viser_primitive(server):
    m = toy_arm_model()
    sc = MujocoScene(server, m)
    get = server.scene.get_handle_by_name
    expected = {"floor": "BoxHandle", "table": "BoxHandle", "base_cyl": "CylinderHandle",
                "link1_cap": "MeshHandle", "link3_ell": "IcosphereHandle",
                "tip": "IcosphereHandle", "tip_mesh": "MeshHandle", "cube_geom": "BoxHandle"}
    for geom, kind in expected.items():
        body = m.body(m.geom(geom).bodyid[0]).name
        h = get(f"/world/{body}/{geom}")
        assert h is not None, geom
        assert type(h).__name__ == kind, (geom, type(h).__name__)
    assert get("/world/world/collision_only") is None  # group 3 (collision) is not drawn
    assert sc.skipped_geoms == []
    # one node per body, geoms are children at their static local pose
    assert [get(f"/world/{m.body(b).name}") is not None for b in range(m.nbody)] == [True] * 6
    ell = get("/world/link3/link3_ell")
    np.testing.assert_allclose(ell.position, m.geom("link3_ell").pos)
    np.testing.assert_allclose(np.asarray(ell.scale), m.geom("link3_ell").size)
    box = get("/world/cube/cube_geom")
    np.testing.assert_allclose(box.dimensions, 2 * m.geom("cube_geom").size)
    cyl = get("/world/base/base_cyl")
    assert cyl.height == pytest.approx(2 * m.geom("base_cyl").size[1])


def test_colours_come_from_geom_rgba_or_material(server):
    m = toy_arm_model()
    MujocoScene(server, m)
    get = server.scene.get_handle_by_name
    np.testing.assert_array_equal(get("/world/link1/link1_cap").color, (51, 115, 204))
    table = m.geom("table").id
    np.testing.assert_allclose(geom_rgba(m, table), [0.55, 0.4, 0.25, 1.0], atol=1e-6)
    np.testing.assert_array_equal(get("/world/world/table").color, (140, 102, 64))


def test_capsule_mesh_extent_matches_mujoco_size():
    v, f = capsule_mesh(0.04, 0.15)
    np.testing.assert_allclose(v.max(0) - v.min(0), [0.08, 0.08, 0.38], atol=2e-3)
    assert f.shape[1] == 3 and f.max() < len(v)


def test_qpos_poses_match_forward_kinematics_and_only_moved_bodies_are_sent(server):
    m = toy_arm_model()
    sc = MujocoScene(server, m)
    ep = synthetic_episode(m, steps=10)
    d = mujoco.MjData(m)
    for t in (3, 7):
        sc.set_qpos(ep["qpos"][t])
        d.qpos[:] = ep["qpos"][t]
        mujoco.mj_kinematics(m, d)
        for b in range(m.nbody):
            h = sc.body_nodes[b]
            np.testing.assert_allclose(h.position, d.xpos[b], atol=1e-6)
            np.testing.assert_allclose(h.wxyz, d.xquat[b], atol=1e-6)
    assert set(sc.moving) == {m.body(n).id for n in ("link1", "link2", "link3", "cube")}
    assert sc.set_qpos(ep["qpos"][7]) == 0          # nothing moved
    q = ep["qpos"][7].copy()
    q[m.jnt_qposadr[m.joint("j3").id]] += 0.3      # only the last link moves
    assert sc.set_qpos(q) == 1
    with pytest.raises(ConfigError, match="qpos"):
        sc.set_qpos(np.zeros(m.nq + 1))


def test_camera_pose_is_in_viser_camera_convention(server):
    m = toy_arm_model()
    sc = MujocoScene(server, m)
    sc.set_qpos(m.qpos0)
    cam = sc.camera_id("wrist")
    assert cam == m.camera("wrist").id and sc.camera_id("nonexistent") == -1
    pos, wxyz = sc.camera_pose(cam)
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, wxyz)
    R = R.reshape(3, 3)
    mj = sc.data.cam_xmat[cam].reshape(3, 3)
    np.testing.assert_allclose(R[:, 2], -mj[:, 2], atol=1e-9)   # viewing direction
    np.testing.assert_allclose(R[:, 1], -mj[:, 1], atol=1e-9)   # image y down
    np.testing.assert_allclose(pos, sc.data.cam_xpos[cam])
    assert sc.camera_fovy(cam) == pytest.approx(np.deg2rad(60))


def test_names_with_slashes_stay_one_node():
    assert node_name("arm/shoulder link") == "arm.shoulder_link"


def _pose_messages(serializer) -> list:
    """(name, type, value) of the position/orientation messages in a scene recording."""
    import msgspec
    import zstandard

    raw = serializer.serialize()
    inner = zstandard.ZstdDecompressor().decompress(
        raw[8:], max_output_size=int.from_bytes(raw[:8], "little"))
    n = int.from_bytes(inner[:8], "little")
    return [(msg["name"], msg["type"], msg.get("position", msg.get("wxyz")))
            for _, msg in msgspec.msgpack.decode(inner[8:8 + n])["messages"]
            if msg["type"] in ("SetPositionMessage", "SetOrientationMessage")]


def test_only_the_moved_body_and_the_changed_part_of_its_pose_are_sent(server):
    m = toy_arm_model()
    sc = MujocoScene(server, m)
    ep = synthetic_episode(m, steps=10)
    sc.set_qpos(ep["qpos"][7])
    q = ep["qpos"][7].copy()
    q[m.jnt_qposadr[m.joint("j3").id]] += 0.3      # only the last link moves
    before = _pose_messages(server.get_scene_serializer())
    rec = server.get_scene_serializer()
    assert sc.set_qpos(q) == 1
    after = _pose_messages(rec)
    assert after[:len(before)] == before
    b = m.body("link3").id    # turns about its own origin: only its orientation is sent
    assert [(name, kind) for name, kind, _ in after[len(before):]] == [
        (sc.node(b), "SetOrientationMessage")]
    np.testing.assert_allclose(after[-1][2], sc.data.xquat[b])
