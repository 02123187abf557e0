"""Continuous projects end to end: clips (sampled evenly, scored through the cache), the simulator's labelled
clips, the CLI (new → sim → tune → eval → export → watch), the shipped project, and the `done` event against the
simulator's geometry.

tiny:itr has random weights: its progress means nothing, so the timing test plants similarities that follow the
simulator's own door (its minimum-jerk angle over time) and the CLI test checks the plumbing, not the verdicts.
"""

from __future__ import annotations

import io
import json
import os

import numpy as np
import pytest

from studio.project.clips import (
    ClipEntry,
    create_clips_project,
    is_continuous_project,
    load_clips_project,
)
from studio.project.format import ProjectError
from studio.tuning.clips import sample_times
from studio.tuning.continuous import ClipError

os.environ.setdefault("MUJOCO_GL", "egl")

#: how far from the labelled time (the door at 90 % of its swing) the `done` event may fire on any held-out clip at
#: 6 frames per second (4.5 frames; the tracker backdates by its filters' lag, what is left is the frame grid, the
#: noise and the levels learnt on other clips), and within how much it falls on average
DONE_TOLERANCE_S = 0.75
MEAN_TOLERANCE_S = 0.3


def test_frames_are_sampled_evenly_in_time_and_trimmed():
    times = np.arange(0, 10.01, 0.1)  # 101 frames at 10 fps
    picks = sample_times(times, 5)
    assert picks == [0, 25, 50, 75, 100]
    trimmed = sample_times(times, 3, start=2.0, end=4.0)
    assert [round(times[i], 6) for i in trimmed] == [2.0, 3.0, 4.0]
    assert sample_times(times[:4], 10) == [0, 1, 2, 3]  # fewer frames than asked: each once
    with pytest.raises(ClipError, match="at least 3"):
        sample_times(times, 5, start=20.0)


def test_project_format_round_trips_and_is_checked(tmp_path):
    project = create_clips_project(tmp_path / "p", start="cold", end="boiling", model="tiny:itr")
    assert is_continuous_project(tmp_path / "p")
    (tmp_path / "frames").mkdir()
    project.add_clip(ClipEntry("c1", str(tmp_path / "frames"), split="eval", fps=5, halfway=1.5))
    project.save()
    again = load_clips_project(tmp_path / "p")
    assert again.clips == project.clips and again.model == "tiny:itr" and again.start_state == "cold"
    assert {p.polarity for p in again.prompts()} == {1, -1}
    with pytest.raises(ProjectError, match="already there"):
        again.add_clip(ClipEntry("c1", str(tmp_path / "frames")))
    with pytest.raises(ProjectError, match="does not exist"):
        again.add_clip(ClipEntry("c2", str(tmp_path / "missing")))
    with pytest.raises(ProjectError, match="split"):
        ClipEntry("c3", "x", split="train").check()
    with pytest.raises(ProjectError, match="after 'start'"):
        ClipEntry("c3", "x", start=2.0, end=1.0).check()
    doc = json.loads((tmp_path / "p" / "project.json").read_text())
    doc["settings"]["n_frames"] = 1
    (tmp_path / "p" / "project.json").write_text(json.dumps(doc))
    with pytest.raises(ProjectError, match="n_frames"):
        load_clips_project(tmp_path / "p")
    # The discrete loader names the project's form instead of a confusing missing field.
    from studio.project import load_project

    with pytest.raises(ProjectError, match="continuous project"):
        load_project(tmp_path / "p")


def test_simulator_labels_come_from_the_geometry():
    from studio.sim.clips import clip_specs, level_time, min_jerk

    assert level_time(0.5, 1.0, 3.0) == pytest.approx(2.0)  # minimum jerk is symmetric
    assert min_jerk((level_time(0.9, 1.0, 3.0) - 1.0) / 2.0) == pytest.approx(0.9)
    specs = clip_specs(6, "door", seed=3)
    assert len({round(s.t_end - s.t_start, 3) for s in specs}) == 6  # several speeds
    for s in specs:
        assert 0 < s.t_start < s.halfway < s.done < s.t_end <= s.duration
        assert s.progress(s.halfway) == pytest.approx(0.5) and s.progress(0.0) == 0.0
    rev = clip_specs(1, "door", seed=3, reverse=True)[0]
    assert rev.progress(0.0) == 1.0 and rev.progress(rev.duration) == 0.0
    with pytest.raises(ValueError, match="unknown change"):
        clip_specs(1, "kettle")


def test_rendered_clips_change_over_time(tmp_path):
    from studio.imageio import read_image
    from studio.sim.clips import clip_specs, render_clips

    specs = clip_specs(1, "door", seed=1, fps=2.0) + clip_specs(1, "light", seed=1, fps=2.0)
    entries = render_clips(tmp_path, specs)
    for spec, entry in zip(specs, entries, strict=True):
        frames = sorted(entry["folder"].glob("frame_*.png"))
        assert len(frames) == int(spec.duration * spec.fps) + 1
        first, last = read_image(frames[0]).astype(int), read_image(frames[-1]).astype(int)
        assert np.abs(first - last).mean() > 10  # the door swung / the lamp came up
        meta = json.loads((entry["folder"] / "clip.json").read_text())
        assert meta["halfway"] == pytest.approx(spec.halfway)
    light = entries[1]["folder"]
    brightness = [read_image(f).mean() for f in sorted(light.glob("frame_*.png"))]
    assert brightness[-1] > brightness[0] + 30


def test_done_event_falls_near_the_simulators_labelled_time():
    """Planted similarities follow the simulator's door (its angle over time, several speeds); the recognizer's
    weights and levels come from tuning on other clips; the tracker's `done` fires within the stated tolerance."""
    from studio.runtime.progress import ProgressTracker
    from studio.sim.clips import clip_specs
    from studio.tuning.clips import tune
    from studio.tuning.clips_planted import plant, planted_kinds
    from studio.tuning.ga_types import GASettings

    kinds, polarity = planted_kinds()
    rng = np.random.default_rng(11)
    base = rng.uniform(0.2, 0.3, len(kinds))
    specs = clip_specs(10, "door", seed=5)
    clips = []
    for s in specs:
        times = np.arange(0.0, s.duration + 1e-9, 1.0 / s.fps)
        clips.append(plant(s.name, times, s.progress(times), kinds, base, rng, noise=0.2, halfway=s.halfway))
    splits = ["opt"] * 6 + ["eval"] * 4
    run = tune(clips, splits, polarity, settings=GASettings(population=60, generations=40), seed=0)
    row = run["settings"]["opt"]
    assert (
        run["settings"]["opt"]["fit"]["eval"]["fit_error"]
        < run["settings"]["all"]["fit"]["eval"]["fit_error"]
    )
    w, (low, high) = np.array(row["weights"]), row["levels"]
    errors = []
    for clip, spec in list(zip(clips, specs, strict=True))[6:]:
        score = (clip.sims * polarity) @ w / w.sum()  # what the runtime's folded direction gives
        tracker = ProgressTracker()
        for t, level in zip(
            clip.times, (score - low) / (high - low), strict=True
        ):  # ProgressPrediction.level
            tracker.update(float(t), float(level))
        done = tracker.event_time("done")
        assert done is not None and abs(done - spec.done) <= DONE_TOLERANCE_S, (spec.name, done, spec.done)
        assert tracker.event_time("started") < tracker.event_time("halfway") < done
        assert abs(tracker.event_time("halfway") - spec.halfway) <= DONE_TOLERANCE_S
        errors.append(abs(done - spec.done))
    assert np.mean(errors) <= MEAN_TOLERANCE_S, errors


def test_cli_clips_in_to_progress_out(tmp_path):
    """new → sim → tune → eval → export → predict → watch: every frame's JSON line carries progress."""
    from studio.cli import main
    from studio.runtime import Recognizer

    p = tmp_path / "door"
    assert main(["clips", "new", str(p), "--states", "closed,open", "--model", "tiny:itr"]) == 0
    assert main(["clips", "sim", str(p), "--n", "3", "--eval", "1", "--fps", "4"]) == 0
    args = [
        "clips",
        "tune",
        str(p),
        "--generations",
        "8",
        "--population",
        "20",
        "--cache",
        str(tmp_path / "c"),
    ]
    assert main(args) == 0
    run = json.loads(next((p / "runs").glob("continuous-*.json")).read_text())
    assert run["n_opt"] == 3 and run["n_eval"] == 1 and set(run["settings"]) == {"opt", "one", "all"}
    assert main(["clips", "eval", str(p), "--plot", str(tmp_path / "clips.html")]) == 0
    page = (tmp_path / "clips.html").read_text()
    assert page.count("<svg") == 4 and "held-out clips" in page  # 3 tuning clips and 1 held out
    assert len(run["curves"]["eval"][0]["curve"]) == len(run["curves"]["eval"][0]["times"])
    out = tmp_path / "door.json"
    assert main(["export", str(p), "-o", str(out)]) == 0  # `studio export` hands a continuous project over
    with pytest.warns(UserWarning, match="random weights"):
        r = Recognizer.load(out)
    clip = load_clips_project(p).clips[-1]
    frames = sorted((p / clip.source).glob("frame_*.png"))
    pred = r.predict(str(frames[0]))
    assert 0.0 <= pred.progress <= 1.0 and pred.state in ("closed", "open")
    import contextlib

    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        assert main(["predict", str(out), str(frames[0]), str(frames[-1]), "--json"]) == 0
    rows = [json.loads(line) for line in printed.getvalue().splitlines()]
    assert [x["image"] for x in rows] == [str(frames[0]), str(frames[-1])]
    assert rows[0]["progress"] == pytest.approx(pred.progress)

    import argparse

    from studio.cli.watch_cmd import register  # noqa: F401 - the real parser below

    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    wargs = parser.parse_args(["watch", str(out), "--source", str(p / clip.source), "--folder-fps", "4"])
    buf = io.StringIO()
    assert wargs.func(wargs, buf) == 0
    lines = [json.loads(line) for line in buf.getvalue().splitlines()]
    rows = [x for x in lines if "type" not in x]
    assert len(rows) == len(frames) and all(0 <= x["progress"]["door"] <= 1 for x in rows)
    assert lines[-1]["type"] == "summary" and lines[-1]["frames"] == len(frames)
    assert all(
        x["event"] in ("started", "halfway", "done", "reset") for x in lines if x.get("type") == "event"
    )
    hysteresis = parser.parse_args(["watch", str(out), "--source", str(p / clip.source), "--p-high", "0.8"])
    with pytest.raises(ValueError, match="--p-high"):
        hysteresis.func(hysteresis, io.StringIO())
    # A discrete recognizer and a continuous one cannot share one watch.
    from tests.test_golden import RECOGNIZER as DISCRETE

    mixed = parser.parse_args(["watch", str(out), str(DISCRETE), "--source", str(p / clip.source)])
    with pytest.raises(ValueError, match="cannot share"):
        mixed.func(mixed, io.StringIO())


def test_shipped_continuous_project_exports_all_from_its_templates_alone(tmp_path):
    from studio.cli import main
    from studio.recognizer.io import load_document

    assert is_continuous_project("door_opening")
    project = load_clips_project("door_opening")
    assert project.form == "continuous" and project.start_state == "closed" and project.end_state == "open"
    out = tmp_path / "all.json"
    assert main(["export", "door_opening", "--setting", "all", "--model", "tiny:itr", "-o", str(out)]) == 0
    doc = load_document(out)
    assert doc["form"] == "continuous" and doc["model_card"]["setting"] == "all"
    assert all(p["weight"] == 1.0 for p in doc["prompts"]) and doc["model_card"]["data"]["n_opt"] == 0
    # OPT needs a run, and says so.
    assert main(["export", "door_opening", "--model", "tiny:itr", "-o", str(tmp_path / "opt.json")]) == 2


def test_clips_from_a_video_and_a_robot_log_are_sampled_evenly(tmp_path):
    """The three kinds of source: a video file, a folder of frames and a ROS 1 bag with its topic."""
    from studio.app.clips_work import sample_clip
    from studio.imageio import encode_png
    from tests.fixtures_robot import FPS, TOPIC, write_ros1_bag, write_video

    frames = [np.full((24, 32, 3), 10 * i, dtype=np.uint8) for i in range(21)]
    video = write_video(tmp_path / "clip.avi", frames)
    bag = write_ros1_bag(tmp_path / "clip.bag", frames)
    folder = tmp_path / "frames"
    folder.mkdir()
    for i, f in enumerate(frames):
        (folder / f"f{i:02d}.png").write_bytes(encode_png(f))
    project = create_clips_project(tmp_path / "p", start="dark", end="bright", model="tiny:itr")
    project.settings["n_frames"] = 5
    project.add_clip(ClipEntry("video", str(video)))
    project.add_clip(ClipEntry("log", str(bag), topic=TOPIC))
    project.add_clip(ClipEntry("folder", str(folder), fps=FPS))
    project.add_clip(ClipEntry("trimmed", str(folder), fps=FPS, start=5 / FPS, end=15 / FPS))
    for entry in project.clips:
        times, got = sample_clip(project, entry)
        assert len(got) == 5 and all(g.shape == (24, 32, 3) for g in got)
        steps = np.diff(times)
        assert np.allclose(steps, steps[0], atol=1.01 / FPS), (entry.name, times)
        # the frames kept are the ones at those times: brightness rises with the frame index
        assert [int(round(g.mean() / 10)) for g in got] == sorted(int(round(g.mean() / 10)) for g in got)
        if entry.name == "trimmed":
            assert times[0] == pytest.approx(5 / FPS) and times[-1] == pytest.approx(15 / FPS)
