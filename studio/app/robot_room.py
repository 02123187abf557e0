"""The simulated room in viser's 3D view, built from the same compiled MuJoCo model the head camera renders.

Every MuJoCo body becomes a viser frame nested like the kinematic tree, holding its visible geoms. Moving the robot
or a door then changes one frame's local pose, so a patrol step sends a message or two rather than the whole robot.
The head camera's frustum hangs from the camera's body and shows the latest render. The Robot tab (robot_tab.py)
owns one RoomView; this module knows nothing of its controls.
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np
import viser

from studio.sim.render import HEIGHT, WIDTH
from studio.sim.scene import STATIONS, Scene

_VISIBLE_GROUPS = (
    0,
    1,
)  # MuJoCo's default visible groups minus 2, the ceiling, so the room is seen from above
# Geoms drawn see-through in the 3D view only, so the default viewpoint (from the south, above) sees the robot.
_SEE_THROUGH = {"wall_south": 0.25}
_CV_FROM_MJ_CAMERA = np.array([0.0, 1.0, 0.0, 0.0])  # 180° about x: MuJoCo cameras look −z with +y up


def _rgb(rgba: np.ndarray) -> tuple[int, int, int]:
    return tuple(int(round(float(c) * 255)) for c in rgba[:3])  # type: ignore[return-value]


def _geom_rgba(m: mujoco.MjModel, g: int) -> np.ndarray:
    """The colour MuJoCo draws: the material's, unless the geom sets its own (non-default) rgba."""
    rgba = m.geom_rgba[g]
    mat = m.geom_matid[g]
    if mat >= 0 and np.allclose(rgba, [0.5, 0.5, 0.5, 1.0]):
        return m.mat_rgba[mat]
    return rgba


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton products of (n, 4) quaternion arrays (w, x, y, z)."""
    aw, ax, ay, az = a.T
    bw, bx, by, bz = b.T
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=1,
    )


def _local_poses(data: mujoco.MjData, m: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray]:
    """Every body's pose in its parent's frame (rows indexed by body id), from mj_kinematics' world poses."""
    parent = m.body_parentid
    rot = data.xmat.reshape(-1, 3, 3)[parent]  # parent → world
    pos = np.einsum("nji,nj->ni", rot, data.xpos - data.xpos[parent])
    inv = data.xquat[parent] * np.array([1.0, -1.0, -1.0, -1.0])
    return pos, _quat_mul(inv, data.xquat)


def _label_xy(name: str) -> tuple[float, float]:
    return {"fridge": (1.2, 4.3), "cabinet": (3.4, 4.4), "door": (5.9, 2.45)}[name]


class RoomView:
    """The room's viser nodes and the poses last sent, so `sync` sends only what moved."""

    def __init__(self, server: viser.ViserServer, scene: Scene, root: str = "/robot_room") -> None:
        self.server = server
        self.scene = scene
        self.root = root
        self._build_scene()

    def _build_scene(self) -> None:
        m, d = self.scene.model, self.scene.data
        sc = self.server.scene
        self.frames: dict[int, Any] = {}
        self._paths = {0: self.root}
        sc.add_frame(self.root, show_axes=False)
        self._sent_pos, self._sent_quat = _local_poses(d, m)
        for b in range(1, m.nbody):  # parents always come before children in MuJoCo's body order
            path = f"{self._paths[m.body_parentid[b]]}/b{b}"
            self._paths[b] = path
            self.frames[b] = sc.add_frame(
                path, show_axes=False, position=self._sent_pos[b], wxyz=self._sent_quat[b]
            )
        self.geoms = 0
        for g in range(m.ngeom):
            if m.geom_group[g] not in _VISIBLE_GROUPS:
                continue
            rgba = _geom_rgba(m, g)
            if rgba[3] <= 0.01:
                continue
            if self._add_geom(g, f"{self._paths[m.geom_bodyid[g]]}/g{g}", rgba):
                self.geoms += 1
        cam_body = m.cam_bodyid[self.scene.camera_id]
        quat = np.zeros(4)
        mujoco.mju_mulQuat(quat, m.cam_quat[self.scene.camera_id], _CV_FROM_MJ_CAMERA)
        self.frustum = sc.add_camera_frustum(
            f"{self._paths[cam_body]}/head_camera",
            fov=self.scene.camera_fovy,
            aspect=WIDTH / HEIGHT,
            scale=0.35,
            color=(40, 110, 230),
            image=np.full((HEIGHT // 2, WIDTH // 2, 3), 200, dtype=np.uint8),
            position=m.cam_pos[self.scene.camera_id],
            wxyz=quat,
        )
        for st in STATIONS:
            x, y = _label_xy(st.name)
            sc.add_label(
                f"{self.root}/label_{st.name}", st.title, position=(x, y, 2.35), anchor="bottom-center"
            )

    def _add_geom(self, g: int, name: str, rgba: np.ndarray) -> bool:
        m, sc = self.scene.model, self.server.scene
        kind, size = m.geom_type[g], m.geom_size[g]
        common = dict(
            position=m.geom_pos[g],
            wxyz=m.geom_quat[g],
            opacity=_SEE_THROUGH.get(m.geom(g).name, None if rgba[3] >= 0.99 else float(rgba[3])),
        )
        color = _rgb(rgba)
        T = mujoco.mjtGeom
        if kind == T.mjGEOM_BOX:
            sc.add_box(name, color=color, dimensions=2 * size, **common)
        elif kind == T.mjGEOM_PLANE:
            dims = (2 * size[0], 2 * size[1], 0.004)
            sc.add_box(
                name, color=color, dimensions=dims, **{**common, "position": m.geom_pos[g] - [0, 0, 0.002]}
            )
        elif kind == T.mjGEOM_SPHERE:
            sc.add_icosphere(name, radius=float(size[0]), color=color, subdivisions=2, **common)
        elif kind in (T.mjGEOM_CYLINDER, T.mjGEOM_CAPSULE):
            height = 2 * size[1] + (2 * size[0] if kind == T.mjGEOM_CAPSULE else 0.0)
            sc.add_cylinder(
                name, radius=float(size[0]), height=float(height), color=color, radial_segments=20, **common
            )
        elif kind == T.mjGEOM_ELLIPSOID:
            sc.add_icosphere(name, radius=1.0, color=color, subdivisions=2, scale=tuple(size), **common)
        elif kind == T.mjGEOM_MESH:
            mesh = m.geom_dataid[g]
            va, vn = m.mesh_vertadr[mesh], m.mesh_vertnum[mesh]
            fa, fn = m.mesh_faceadr[mesh], m.mesh_facenum[mesh]
            sc.add_mesh_simple(
                name,
                vertices=m.mesh_vert[va : va + vn],
                faces=m.mesh_face[fa : fa + fn],
                color=color,
                flat_shading=False,
                **common,
            )
        else:
            return False
        return True

    def sync(self) -> None:
        """Send the frames whose pose changed since the last sync (after the scene moved)."""
        self.scene.forward()
        pos, quat = _local_poses(self.scene.data, self.scene.model)
        moved = (np.abs(pos - self._sent_pos).max(axis=1) > 1e-5) | (
            np.abs(quat - self._sent_quat).max(axis=1) > 1e-6
        )
        moved[0] = False  # the world body is the root frame
        with self.server.atomic():
            for b in np.flatnonzero(moved):
                self.frames[b].position, self.frames[b].wxyz = pos[b].copy(), quat[b].copy()
        self._sent_pos[moved], self._sent_quat[moved] = pos[moved], quat[moved]

    def robot_frame_position(self) -> np.ndarray:
        """The base's world position as last sent to viser (what a browser shows)."""
        b = mujoco.mj_name2id(self.scene.model, mujoco.mjtObj.mjOBJ_BODY, "robot")
        return np.array(self.frames[b].position, dtype=float, copy=True)
