"""The simulated room: one compiled MuJoCo model with the Fetch, the kitchen cabinet and our fridge and door."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from studio.sim.scene import STATION_NAMES, STATIONS, RobotPose, Scene, SceneError, scene_xml, station


@pytest.fixture(scope="module")
def scene() -> Scene:
    return Scene()


def _body_pos(scene: Scene, body: str) -> np.ndarray:
    return scene.data.xpos[mujoco.mj_name2id(scene.model, mujoco.mjtObj.mjOBJ_BODY, body)].copy()


def test_the_packaged_robot_and_cabinet_are_grafted_in(scene):
    m = scene.model
    # Fetch's meshes come from gymnasium-robotics' site-packages, found without network or import side effects.
    assert m.nmesh >= 18
    assert "gymnasium_robotics" in scene_xml()
    for body in ("robot0:base_link", "robot0:head_tilt_link", "hingecab", "hingeleftdoor", "fridge_door"):
        assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, body) >= 0, body
    # The Fetch is carried by our planar base, not its own free slides.
    assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "robot0:slide0") < 0


def test_stations_are_in_patrol_order_and_their_hinges_exist(scene):
    assert STATION_NAMES == ("fridge", "cabinet", "door")
    for st in STATIONS:
        for joint, _sign in st.joints:
            assert mujoco.mj_name2id(scene.model, mujoco.mjtObj.mjOBJ_JOINT, joint) >= 0, joint
        lo, hi = st.open_range
        assert 0 < lo < hi <= st.max_angle


def test_states_set_hinge_angles_and_move_the_doors(scene):
    rng = np.random.default_rng(0)
    for name, body in (("fridge", "fridge_door"), ("door", "room_door"), ("cabinet", "hingeleftdoor")):
        scene.set_state(name, "closed")
        scene.forward()
        assert scene.hinge(name) == 0.0
        geom_closed = scene.data.geom_xpos[scene.model.body_geomadr[_body_id(scene, body)]].copy()
        angle = scene.set_state(name, "open", rng)
        scene.forward()
        lo, hi = station(name).open_range
        assert lo <= angle <= hi and scene.hinge(name) == pytest.approx(angle)
        geom_open = scene.data.geom_xpos[scene.model.body_geomadr[_body_id(scene, body)]].copy()
        assert np.linalg.norm(geom_open - geom_closed) > 0.05, f"{name}: the door did not swing"
        scene.set_state(name, "closed")


def _body_id(scene: Scene, body: str) -> int:
    return mujoco.mj_name2id(scene.model, mujoco.mjtObj.mjOBJ_BODY, body)


def test_the_cabinet_doors_swing_opposite_ways_from_one_angle(scene):
    scene.set_hinge("cabinet", 1.0)
    q = scene.data.qpos
    left = q[
        scene.model.jnt_qposadr[
            mujoco.mj_name2id(scene.model, mujoco.mjtObj.mjOBJ_JOINT, "left_hinge_cabinet")
        ]
    ]
    right = q[
        scene.model.jnt_qposadr[
            mujoco.mj_name2id(scene.model, mujoco.mjtObj.mjOBJ_JOINT, "right_hinge_cabinet")
        ]
    ]
    assert left == pytest.approx(-1.0) and right == pytest.approx(1.0)
    scene.set_hinge("cabinet", 0.0)


def test_doors_open_into_free_space(scene):
    """The fridge door swings into the room (−y), the room door out into the corridor (+x)."""
    scene.set_hinge("fridge", math.radians(90))
    scene.set_hinge("door", math.radians(90))
    scene.forward()
    fridge_panel = scene.data.geom_xpos[
        mujoco.mj_name2id(scene.model, mujoco.mjtObj.mjOBJ_GEOM, "fridge_door_panel")
    ]
    door_panel = scene.data.geom_xpos[
        mujoco.mj_name2id(scene.model, mujoco.mjtObj.mjOBJ_GEOM, "room_door_panel")
    ]
    assert fridge_panel[1] < 4.62 - 0.36 - 0.2
    assert door_panel[0] > 6.2
    scene.set_hinge("fridge", 0.0)
    scene.set_hinge("door", 0.0)


def test_bad_stations_states_and_angles_are_refused(scene):
    with pytest.raises(SceneError, match="unknown station 'sofa'"):
        scene.set_hinge("sofa", 0.0)
    with pytest.raises(SceneError, match="unknown state 'ajar'"):
        scene.set_state("fridge", "ajar")
    with pytest.raises(SceneError, match="outside"):
        scene.set_hinge("fridge", 3.5)
    with pytest.raises(SceneError, match="outside"):
        scene.set_hinge("door", float("nan"))
    assert scene.hinge("fridge") == 0.0  # a refused angle changes nothing


def test_the_robot_pose_moves_the_head_camera(scene):
    scene.set_robot(RobotPose(x=1.0, y=1.0, yaw=0.0))
    scene.forward()
    p1, r1 = scene.camera_pose()
    scene.set_robot(RobotPose(x=2.0, y=1.5, yaw=math.pi / 2, torso=0.35))
    scene.forward()
    p2, r2 = scene.camera_pose()
    # The head sits over the base, a little ahead of it.
    assert np.linalg.norm(p1[:2] - [1.0, 1.0]) < 0.4 and p1[0] > 1.0
    assert np.linalg.norm(p2[:2] - [2.0, 1.5]) < 0.4 and p2[1] > 1.5
    assert p2[2] > p1[2]  # the torso lifted the head
    # OpenCV convention: +z looks forward, which for yaw π/2 is +y.
    assert r2[:, 2][1] > 0.9
    assert r1[:, 2][0] > 0.9
    assert scene.robot_pose.yaw == pytest.approx(math.pi / 2)
