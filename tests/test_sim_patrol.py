"""The patrol with REAL recognizers (studio.runtime on the tiny:itr model, random weights).

A recognizer "forced" to an answer is a real recognizer JSON whose threshold lies below (always open) or above
(always closed) every score. A "calibrated" one has its threshold between the scores of the patrol's own open and
closed images of a station, so it tells them apart: that is what lets a test see close → look again → closed.
Scores from random weights mean nothing beyond these images.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from studio import recognizer as rec
from studio.cli import main
from studio.imageio import read_image
from studio.models import create_scorer
from studio.prompts import expand
from studio.runtime import Recognizer
from studio.sim.patrol import (
    CLOSE,
    GIVE_UP,
    GO_ON,
    LEAVE,
    STOP,
    Patrol,
    PatrolError,
    closing_angles,
    drive_path,
    random_weights_note,
    verdict,
)
from studio.sim.render import HeadCamera
from studio.sim.scene import STATION_NAMES, RobotPose, Scene, station


@pytest.fixture(scope="module")
def scorer():
    return create_scorer("tiny:itr")


def _document(scorer, states=("open", "closed"), threshold: float = 0.0) -> dict:
    prompts = expand(["a photo of an [open, closed] door"])
    doc = rec.build(
        kind="itr",
        prompts=prompts,
        weights=[1.0] * len(prompts),
        states=states,
        spec="tiny:itr",
        weights_sha256=scorer.weights_sha256,
        preprocess=scorer.preprocess_contract(),
        card=rec.model_card(spec="tiny:itr", setting="all"),
        text_embeddings=scorer.embed_texts([p.text for p in prompts]),
    )
    doc["decision"]["threshold"] = float(threshold)
    return doc


def _save(doc: dict, path: Path) -> Path:
    rec.save(doc, path)
    return path


@pytest.fixture(scope="module")
def files(scorer, tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("recognizers")
    return {
        # An ITR score is a mean of unit·(mean of unit) vectors, in [-1, 1]: the thresholds' own range limits
        "open": _save(_document(scorer, threshold=-1.0), d / "always_open.json"),
        "closed": _save(_document(scorer, threshold=1.0), d / "always_closed.json"),
    }


@pytest.fixture(scope="module")
def forced(files, scorer) -> dict[str, Recognizer]:
    return {answer: Recognizer.load(path, scorer=scorer) for answer, path in files.items()}


def _scene(**angles: float) -> Scene:
    scene = Scene()
    for name, angle in angles.items():
        scene.set_hinge(name, angle)
    return scene


def test_closing_moves_the_hinge_through_intermediate_angles_and_ends_closed():
    start = math.radians(90)
    angles = closing_angles(start, 30)
    assert len(angles) == 30 and angles[-1] == 0.0
    assert np.all(np.diff(angles) < 0), "a closing hinge only ever closes"
    inner = angles[:-1]
    assert np.all((inner > 0) & (inner < start))
    assert np.sum((angles > 0.2 * start) & (angles < 0.8 * start)) >= 10  # not a jump
    with pytest.raises(ValueError):
        closing_angles(start, 0)


def test_a_drive_turns_then_goes_in_small_steps_and_arrives():
    start, goal = RobotPose(1.0, 1.0, 0.0), RobotPose(2.0, 3.0, math.pi / 2, head_tilt=0.3)
    path = drive_path(start, goal, step=0.05)
    steps = [math.hypot(b.x - a.x, b.y - a.y) for a, b in zip([start, *path[:-1]], path, strict=True)]
    assert max(steps) <= 0.05 + 1e-9
    last = path[-1]
    assert (last.x, last.y, last.head_tilt) == pytest.approx((2.0, 3.0, 0.3))
    assert math.cos(last.yaw - goal.yaw) == pytest.approx(1.0)


def test_all_closed_goes_on_twice_then_reports_the_closed_door_and_stops(forced, tmp_path):
    patrol = Patrol(_scene(), {n: forced["closed"] for n in STATION_NAMES}, seed=1, log_dir=tmp_path)
    result = patrol.run()
    assert [(d.station, d.verdict, d.action) for d in result.decisions] == [
        ("fridge", "closed", GO_ON),
        ("cabinet", "closed", GO_ON),
        ("door", "closed", STOP),
    ]
    assert not result.left_room and "reported and stopped" in result.outcome
    assert patrol.scene.robot_pose.x < 6.0  # still in the room
    for d in result.decisions:
        assert d.image_path.is_file() and np.array_equal(read_image(d.image_path), d.image)
    log = json.loads(result.log_path.read_text())
    assert [x["action"] for x in log["decisions"]] == [GO_ON, GO_ON, STOP]
    assert log["decisions"][0]["image"] == result.decisions[0].image_path.name


def test_open_fridge_and_cabinet_are_closed_and_an_open_door_is_left_through(forced):
    scene = _scene(fridge=math.radians(95), cabinet=math.radians(80), door=math.radians(95))
    patrol = Patrol(scene, {n: forced["open"] for n in STATION_NAMES}, seed=2, max_closes=2, close_steps=25)
    hinge_angles: dict[str, list[float]] = {n: [] for n in STATION_NAMES}
    events = []
    for event in patrol.events():
        events.append(event.kind)
        if event.kind == "hinge":
            hinge_angles[event.station].append(event.hinges[event.station])
    result = patrol.result
    # Always "open": close, look again, close again, then give up and go on; at the door, leave.
    assert [(d.station, d.action) for d in result.decisions] == [
        ("fridge", CLOSE),
        ("fridge", CLOSE),
        ("fridge", GIVE_UP),
        ("cabinet", CLOSE),
        ("cabinet", CLOSE),
        ("cabinet", GIVE_UP),
        ("door", LEAVE),
    ]
    for name, start in (("fridge", math.radians(95)), ("cabinet", math.radians(80))):
        first = np.array(hinge_angles[name][:25])
        assert first[-1] == 0.0 and np.all(np.diff(first) < 0)
        assert np.sum((first > 0.1) & (first < start - 0.1)) >= 10
        assert scene.hinge(name) == 0.0
    assert result.decisions[0].angle == pytest.approx(math.radians(95))
    assert result.decisions[1].angle == 0.0  # the second look sees the closed fridge
    assert scene.hinge("door") == pytest.approx(math.radians(95))  # leaving does not close the door
    assert result.left_room and scene.robot_pose.x > 7.0  # out in the corridor
    assert events[-1] == "done" and "move" in events


def test_close_then_recognise_again_goes_on_once_the_recognizer_sees_it_closed(scorer, forced, tmp_path):
    # Take the patrol's own open and closed fridge images (same seed → same pose and lighting) ...
    probe = Patrol(
        _scene(fridge=math.radians(90)), {n: forced["open"] for n in STATION_NAMES}, seed=3, max_closes=1
    ).run()
    open_img, closed_img = probe.decisions[0].image, probe.decisions[1].image
    assert probe.decisions[1].angle == 0.0
    # ... and calibrate a real recognizer between their scores, naming the states so that "open" is whichever
    # side the open image falls on.
    plain = Recognizer.from_document(_document(scorer), scorer=scorer)
    s_open, s_closed = (float(s) for s in plain.scores([open_img, closed_img]))
    assert s_open != s_closed
    states = ("open", "closed") if s_open > s_closed else ("closed", "open")
    path = _save(
        _document(scorer, states=states, threshold=(s_open + s_closed) / 2), tmp_path / "fridge.json"
    )
    fridge = Recognizer.load(path, scorer=scorer)
    assert fridge.predict(open_img).state == "open" and fridge.predict(closed_img).state == "closed"

    recognizers = {"fridge": fridge, "cabinet": forced["closed"], "door": forced["open"]}
    result = Patrol(_scene(fridge=math.radians(90)), recognizers, seed=3).run()
    assert [(d.station, d.attempt, d.verdict, d.action) for d in result.decisions] == [
        ("fridge", 1, "open", CLOSE),
        ("fridge", 2, "closed", GO_ON),
        ("cabinet", 1, "closed", GO_ON),
        ("door", 1, "open", LEAVE),
    ]
    assert result.decisions[0].score == pytest.approx(s_open, abs=1e-5)


def test_a_patrol_needs_a_recognizer_per_station(forced):
    with pytest.raises(PatrolError, match="no recognizer for station.*door"):
        Patrol(_scene(), {"fridge": forced["open"], "cabinet": forced["open"]})
    with pytest.raises(PatrolError, match="no predict"):
        Patrol(_scene(), {"fridge": forced["open"], "cabinet": forced["open"], "door": object()})


def test_only_random_weight_recognizers_are_flagged(forced):
    real = Recognizer.from_document(json.loads(json.dumps(forced["open"].doc)), scorer=forced["open"].scorer)
    real.doc["model_card"]["random_weights"] = False
    assert random_weights_note({"fridge": real, "cabinet": real}) is None
    note = random_weights_note({"fridge": real, "cabinet": forced["open"]})
    assert note is not None and "for cabinet " in note and "fridge" not in note


def test_verdict_reads_the_state_name_or_else_the_label(forced):
    assert verdict(forced["open"].decide(0.0)) == "open"
    assert verdict(forced["closed"].decide(0.0)) == "closed"
    with pytest.raises(PatrolError, match="label"):
        verdict(object())


def test_stop_ends_a_running_patrol(forced):
    patrol = Patrol(_scene(), {n: forced["closed"] for n in STATION_NAMES}, seed=0)
    kinds = []
    for event in patrol.events():
        kinds.append(event.kind)
        if len(kinds) == 5:
            patrol.stop()
    assert patrol.result.outcome == "stopped by the user"
    assert patrol.result.decisions == [] and kinds[-1] == "done"


def test_the_camera_is_bound_to_its_thread():
    import threading

    camera = HeadCamera(Scene())
    errors = []
    t = threading.Thread(target=lambda: errors.append(_try(camera.render)))
    t.start()
    t.join()
    assert "thread" in str(errors[0])
    camera.close()


def _try(fn):
    try:
        fn()
    except RuntimeError as err:
        return err
    return None


def test_the_patrol_command_prints_image_verdict_score_and_action_per_station(files, tmp_path, capsys):
    log = tmp_path / "log"
    rc = main(
        [
            "sim",
            "patrol",
            "--recognizers",
            str(files["closed"]),
            str(files["closed"]),
            str(files["closed"]),
            "--states",
            "open,closed,random",
            "--seed",
            "4",
            "--log",
            str(log),
        ]
    )
    out = capsys.readouterr().out
    assert rc == 0, out
    lines = [line for line in out.splitlines() if " look " in line]
    assert len(lines) == 3
    for line, name in zip(lines, STATION_NAMES, strict=True):
        assert line.startswith(name) and "verdict closed" in line and "score " in line and "action: " in line
        image = Path(line.split("image ")[1].split()[0])
        assert image.is_file() and image.parent == log
    hinges = next(line for line in out.splitlines() if line.startswith("initial hinges: "))
    fridge_deg = float(hinges.split("fridge ")[1].split("°")[0])
    lo, hi = (math.degrees(a) for a in station("fridge").open_range)
    assert lo - 1 <= fridge_deg <= hi + 1 and "cabinet 0°" in hinges
    assert "outcome: Room door closed: reported and stopped" in out
    assert "WARNING: the recognizers for fridge, cabinet, door have random weights" in out
    assert (log / "patrol.json").is_file()


def test_the_patrol_command_rejects_bad_states_and_missing_files(files, tmp_path, capsys):
    three = [str(files["open"])] * 3
    assert main(["sim", "patrol", "--recognizers", *three, "--states", "open,shut,open"]) == 2
    assert "--states needs 3" in capsys.readouterr().err
    assert main(["sim", "patrol", "--recognizers", str(tmp_path / "nope.json"), *three[:2]]) == 2
    assert "no such file" in capsys.readouterr().err


# --- the Robot tab on a real viser server (no browser: the app's browser test opens the tab) -------------------


@pytest.fixture
def server():
    import socket

    import viser

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    srv = viser.ViserServer(host="127.0.0.1", port=port, verbose=False)
    yield srv
    srv.stop()


def _mount(server, tmp_path, **kw):
    from studio.sim.viser_view import mount_robot_tab

    tab = server.gui.add_tab_group().add_tab("Robot")
    view = mount_robot_tab(
        server, tab, projects_dir=tmp_path / "projects", step_delay=0, log_dir=tmp_path, **kw
    )
    view.preview_thread.join(60)  # the first camera picture, rendered in the background, is in place
    return view


def test_the_tab_builds_the_room_robot_and_head_camera_frustum_from_the_model(server, tmp_path):
    view = _mount(server, tmp_path)
    m = view.scene.model
    assert len(view.frames) == m.nbody - 1
    assert view.geoms >= 60  # walls, furniture and the Fetch's meshes
    meshes = [n for n in server.scene._handle_from_node_name if "/g" in n]
    assert len(meshes) == view.geoms
    assert view.frustum.name.endswith("/head_camera") and view.frustum.image is not None
    # The robot's frame sits where the scene put the base.
    pose = view.scene.robot_pose
    assert view.robot_frame_position() == pytest.approx([pose.x, pose.y, 0.0])


def test_the_head_camera_shows_a_real_picture_from_the_start(server, tmp_path):
    view = _mount(server, tmp_path)
    first = view.last_image
    assert first is not None and first.shape == (240, 320, 3)
    assert first.std() > 10  # a rendered room, not the flat grey placeholder
    assert view.frustum.image is first


def test_the_hinge_checkboxes_move_the_doors_in_the_scene(server, tmp_path):
    import mujoco

    view = _mount(server, tmp_path)
    door = mujoco.mj_name2id(view.scene.model, mujoco.mjtObj.mjOBJ_BODY, "fridge_door")
    view.checkboxes["fridge"].value = False
    closed = np.array(view.frames[door].wxyz)
    assert view.scene.hinge("fridge") == 0.0
    view.checkboxes["fridge"].value = True  # as a click in the browser would
    lo, hi = station("fridge").open_range
    assert lo <= view.scene.hinge("fridge") <= hi
    assert not np.allclose(view.frames[door].wxyz, closed)  # the viser frame followed
    view.preview_thread.join(60)  # and the head camera re-rendered what it sees now


def test_exported_recognizers_are_offered_per_station(server, tmp_path, files):
    exports = tmp_path / "projects" / "kitchen" / "exports"
    exports.mkdir(parents=True)
    for stem in ("fridge-itr", "cabinet-itr", "room-door-itr"):
        (exports / f"{stem}.json").write_text(files["open"].read_text())
    view = _mount(server, tmp_path)
    assert view.dropdowns["fridge"].value == "kitchen/exports/fridge-itr.json"
    assert view.dropdowns["cabinet"].value == "kitchen/exports/cabinet-itr.json"
    assert view.dropdowns["door"].value == "kitchen/exports/room-door-itr.json"
    assert view.chosen_path("door") == exports / "room-door-itr.json"
    view.choose("door", files["closed"])  # a typed path wins over the list
    assert view.chosen_path("door") == files["closed"]


def test_the_patrol_button_runs_the_patrol_and_shows_images_verdicts_and_the_log(server, tmp_path, files):
    view = _mount(server, tmp_path)
    view.patrol_button.value = True  # a click before choosing recognizers: refused with a message
    assert "choose a recognizer" in view.status.content and not view.running
    for name in STATION_NAMES:
        view.choose(name, files["closed"])
    view.checkboxes["fridge"].value = True
    start = view.robot_frame_position()
    view.patrol_button.value = True
    assert view.running and view.patrol_button.disabled and view.checkboxes["door"].disabled
    with pytest.raises(RuntimeError, match="during a patrol"):
        view.set_state("door", "open")
    assert view.wait(120), "the patrol did not finish"
    assert not view.error, view.error
    assert [(d.station, d.action) for d in view.decisions] == [
        ("fridge", GO_ON),
        ("cabinet", GO_ON),
        ("door", STOP),
    ]
    assert "reported and stopped" in view.outcome and "Outcome" in view.outcome_md.content
    assert "score" in view.verdict_md.content and STOP in view.verdict_md.content
    for md in (view.verdict_md, view.outcome_md):  # tiny:itr recognizers: the tab says so
        assert "random weights" in md.content and "mean nothing" in md.content
    assert len(view._log_handles) == 3  # one thumbnail per decision
    assert view.frustum.image is view.last_image and view.camera_image.image is view.last_image
    assert np.linalg.norm(view.robot_frame_position() - start) > 1.0  # the robot drove to the door
    assert not view.patrol_button.disabled and not view.checkboxes["door"].disabled
    assert (tmp_path / "patrol-001" / "patrol.json").is_file()
