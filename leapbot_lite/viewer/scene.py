"""MuJoCo model -> viser scene: one node per body, geoms as its children, poses from ``qpos``.

Layout of the scene tree (``root`` defaults to ``/world``)::

    /world/<body>            a frame per body (world pose = MuJoCo ``xpos`` / ``xquat``)
    /world/<body>/<geom>     its geoms at the static ``geom_pos`` / ``geom_quat``

Per frame only the bodies that can move (not welded to the world) and whose pose changed are
sent, from logged joint positions (``set_qpos``: ``mj_kinematics`` on a private ``MjData``).
MuJoCo's quaternion convention (w, x, y, z) is viser's ``wxyz``.
"""

from __future__ import annotations

import copy
import logging
import threading

import numpy as np

from leapbot_lite.config import check

log = logging.getLogger(__name__)

DEFAULT_GROUPS = (0, 1, 2)  # MuJoCo's default visible geom groups (group 3+ = collision)
_DEFAULT_RGBA = np.array([0.5, 0.5, 0.5, 1.0], dtype=np.float32)
_PLANE_THICKNESS = 0.002
_INFINITE_PLANE = 3.0  # half-size drawn for a plane of size 0 (infinite)


def node_name(name: str) -> str:
    """A MuJoCo element name as one viser path component (``/`` and spaces -> ``.`` / ``_``)."""
    return name.replace("/", ".").replace(" ", "_")


def geom_rgba(model, g: int) -> np.ndarray:
    """The colour MuJoCo draws geom ``g`` with: its rgba unless default and it has a material."""
    rgba = np.asarray(model.geom_rgba[g], dtype=np.float32)
    mat = int(model.geom_matid[g])
    if mat >= 0 and np.allclose(rgba, _DEFAULT_RGBA):
        rgba = np.asarray(model.mat_rgba[mat], dtype=np.float32)
    return rgba


def _rgb255(rgba: np.ndarray) -> tuple[int, int, int]:
    return tuple(int(round(255 * float(np.clip(c, 0, 1)))) for c in rgba[:3])


def capsule_mesh(radius: float, half_length: float, segments: int = 16):
    """A capsule along +Z (MuJoCo's convention): vertices ``(V, 3)`` float32, faces ``(F, 3)``."""
    import trimesh

    m = trimesh.creation.capsule(height=2 * half_length, radius=radius, count=[segments, segments])
    return np.asarray(m.vertices, np.float32), np.asarray(m.faces, np.uint32)


def mesh_geometry(model, g: int):
    """Vertices ``(V, 3)`` and faces ``(F, 3)`` of mesh geom ``g`` in the geom frame."""
    mid = int(model.geom_dataid[g])
    v0, nv = int(model.mesh_vertadr[mid]), int(model.mesh_vertnum[mid])
    f0, nf = int(model.mesh_faceadr[mid]), int(model.mesh_facenum[mid])
    verts = np.asarray(model.mesh_vert[v0:v0 + nv], np.float32)
    faces = np.asarray(model.mesh_face[f0:f0 + nf], np.uint32)
    return verts, faces


class MujocoScene:
    """Build the viser scene of a MuJoCo ``model`` (geom ``groups`` drawn) and move it frame by
    frame; ``set_qpos`` holds a lock (viser callbacks run on a pool)."""

    def __init__(self, server, model, root: str = "/world", groups=DEFAULT_GROUPS):
        import mujoco

        self.server, self.scene = server, server.scene
        # a private copy: episodes may set their own camera fields (perturbed cameras)
        self.model, self.root = copy.copy(model), root.rstrip("/")
        self.data = mujoco.MjData(model)
        self.groups = tuple(int(g) for g in groups)
        self._lock = threading.RLock()
        self.body_nodes: dict[int, object] = {}
        self.body_names = [node_name(model.body(b).name) or f"body{b}"
                           for b in range(model.nbody)]
        mocap = np.asarray(model.body_mocapid) >= 0
        self.moving = np.flatnonzero((np.asarray(model.body_weldid) != 0) | mocap)
        self._sent_pos = np.full((model.nbody, 3), np.nan)
        self._sent_quat = np.full((model.nbody, 4), np.nan)
        self.skipped_geoms: list[str] = []
        self._build()

    # ------------------------------------------------------------------ building
    def node(self, b: int) -> str:
        """Scene path of body ``b``."""
        return f"{self.root}/{self.body_names[b]}"

    def _build(self) -> None:
        import mujoco

        m, d = self.model, self.data
        mujoco.mj_kinematics(m, d)
        for b in range(m.nbody):
            self.body_nodes[b] = self.scene.add_frame(
                self.node(b), show_axes=False, position=d.xpos[b].copy(), wxyz=d.xquat[b].copy())
            self._sent_pos[b], self._sent_quat[b] = d.xpos[b], d.xquat[b]
        for g in range(m.ngeom):
            rgba = geom_rgba(m, g)
            if int(m.geom_group[g]) in self.groups and rgba[3] > 0:
                self._add_geom(g, rgba)

    def _add_geom(self, g: int, rgba: np.ndarray):
        import mujoco

        m = self.model
        T = mujoco.mjtGeom
        gtype = int(m.geom_type[g])
        size = np.asarray(m.geom_size[g], np.float64)
        label = node_name(m.geom(g).name) or f"geom{g}"
        name = f"{self.node(int(m.geom_bodyid[g]))}/{label}"
        pose = dict(position=np.asarray(m.geom_pos[g], np.float64),
                    wxyz=np.asarray(m.geom_quat[g], np.float64))
        style = dict(color=_rgb255(rgba))
        if rgba[3] < 1:
            style["opacity"] = float(rgba[3])
        s = self.scene
        if gtype == T.mjGEOM_PLANE:
            sx, sy = (v if v > 0 else _INFINITE_PLANE for v in size[:2])
            pos = pose["position"] - _PLANE_THICKNESS / 2 * _quat_z(pose["wxyz"])
            return s.add_box(name, dimensions=(2 * sx, 2 * sy, _PLANE_THICKNESS), position=pos,
                             wxyz=pose["wxyz"], receive_shadow=True, **style)
        if gtype == T.mjGEOM_BOX:
            return s.add_box(name, dimensions=tuple(2 * size), **pose, **style)
        if gtype == T.mjGEOM_SPHERE:
            return s.add_icosphere(name, radius=float(size[0]), subdivisions=2, **pose, **style)
        if gtype == T.mjGEOM_ELLIPSOID:
            return s.add_icosphere(name, radius=1.0, subdivisions=2, scale=tuple(size), **pose,
                                   **style)
        if gtype == T.mjGEOM_CYLINDER:
            return s.add_cylinder(name, radius=float(size[0]), height=float(2 * size[1]),
                                  radial_segments=24, **pose, **style)
        if gtype == T.mjGEOM_CAPSULE:
            v, f = capsule_mesh(float(size[0]), float(size[1]))
            return s.add_mesh_simple(name, v, f, **pose, **style)
        if gtype == T.mjGEOM_MESH:
            v, f = mesh_geometry(m, g)
            return s.add_mesh_simple(name, v, f, flat_shading=True, **pose, **style)
        self.skipped_geoms.append(name)  # hfield, sdf: not used by the world
        log.warning("viewer: geom %s of type %d is not drawn", name, gtype)

    # ------------------------------------------------------------------ updates
    def set_qpos(self, qpos) -> int:
        """Pose every body from joint positions ``qpos (nq,)`` (forward kinematics), sending
        the moved bodies' poses in one ``server.atomic()`` window; returns how many moved."""
        import mujoco

        qpos = np.asarray(qpos, dtype=np.float64)
        check(qpos.shape == (self.model.nq,), "qpos", f"shape ({self.model.nq},) (model nq)",
              qpos.shape)
        with self._lock:
            self.data.qpos[:] = qpos
            mujoco.mj_kinematics(self.model, self.data)
            mujoco.mj_comPos(self.model, self.data)
            mujoco.mj_camlight(self.model, self.data)
            xpos, xquat, ids = self.data.xpos, self.data.xquat, self.moving
            dp = np.abs(xpos[ids] - self._sent_pos[ids]).max(axis=1)
            dq = np.abs(xquat[ids] - self._sent_quat[ids]).max(axis=1)
            changed = ids[~((dp < 1e-6) & (dq < 1e-6))]  # NaN (never sent) counts as changed
            with self.server.atomic():
                for b in changed:
                    handle = self.body_nodes[b]
                    handle.position = xpos[b]
                    handle.wxyz = xquat[b]
            self._sent_pos[changed], self._sent_quat[changed] = xpos[changed], xquat[changed]
            return len(changed)

    # ------------------------------------------------------------------ cameras
    def camera_id(self, name: str) -> int:
        """Id of the camera called ``name`` or ending in ``/name`` (dm_control namespaces)."""
        names = [self.model.camera(i).name for i in range(self.model.ncam)]
        return next((i for i, n in enumerate(names) if n == name or n.endswith("/" + name)), -1)

    def camera_pose(self, cam: int) -> tuple[np.ndarray, np.ndarray]:
        """World pose of camera ``cam`` in viser's (OpenCV) convention: position, wxyz (MuJoCo
        cameras look along -z with +y up, viser's along +z with +y down). Valid after
        ``set_qpos``."""
        import mujoco

        with self._lock:
            R = self.data.cam_xmat[cam].reshape(3, 3) @ np.diag([1.0, -1.0, -1.0])
            quat = np.zeros(4)
            mujoco.mju_mat2Quat(quat, R.reshape(-1))
            return self.data.cam_xpos[cam].copy(), quat

    def camera_fovy(self, cam: int) -> float:
        """Vertical field of view of camera ``cam`` in radians."""
        return float(np.deg2rad(self.model.cam_fovy[cam]))


def _quat_z(wxyz: np.ndarray) -> np.ndarray:
    """The z axis of a rotation given as a (w, x, y, z) quaternion."""
    w, x, y, z = wxyz
    return np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])
