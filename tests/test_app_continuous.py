"""The continuous studio on a real viser server with the real tiny:itr model: clip list → add a clip → score →
tune (a short GA) → Results → Export → `Recognizer.load` on a held-out clip, whose `done` event falls within the
stated tolerance (tests/test_continuous_clips.DONE_TOLERANCE_S) of the simulator's labelled time.

tiny:itr has random weights, so a rendered door means nothing to it. The clips here are planted in image space
instead: each frame blends two fixed pictures, by an amount chosen (from tiny:itr's own response to the blend,
measured once) so that the prompts' weighted similarity follows the simulator's door angle over time — its
minimum-jerk profile, speeds and labelled times (studio.sim.clips). The app then has to get everything else right:
sampling, scoring, the GA on the fit, the levels and the runtime's tracker.
"""

from __future__ import annotations

import json
import types
import warnings
from pathlib import Path

import numpy as np
import pytest

from studio.imageio import encode_png
from studio.project.clips import create_clips_project, load_clips_project
from tests.test_continuous_clips import DONE_TOLERANCE_S
from tests.workers import free_port

CLICK = types.SimpleNamespace(client=None)
FPS = 6.0
SIZE = 64
A = np.full((SIZE, SIZE, 3), (150, 110, 70), dtype=np.uint8)  # the start state's picture
B = np.full((SIZE, SIZE, 3), (20, 20, 30), dtype=np.uint8)  # the end state's


def blend(q: float) -> np.ndarray:
    return np.clip((1.0 - q) * A + q * B + 0.5, 0, 255).astype(np.uint8)


def warp(scorer, prompts) -> tuple[np.ndarray, np.ndarray]:
    """(blend amount q, progress of its similarity) on a grid: tiny:itr's weighted similarity (equal weights) of the
    blends, normalised and made monotone, so a wanted progress maps back to the blend that shows it."""
    qs = np.linspace(0.0, 1.0, 21)
    emb = np.asarray(scorer.embed_images([blend(q).astype(np.float32) / 255 for q in qs]), dtype=np.float64)
    emb /= np.linalg.norm(emb, axis=1, keepdims=True)
    text = np.asarray(scorer.embed_texts([p.text for p in prompts]), dtype=np.float64)
    text /= np.linalg.norm(text, axis=1, keepdims=True)
    s = (emb @ text.T * [p.polarity for p in prompts]).mean(axis=1)
    x = np.maximum.accumulate((s - s[0]) / (s[-1] - s[0]))
    return qs, x


def write_clip(folder: Path, spec, qs: np.ndarray, x: np.ndarray) -> list[float]:
    folder.mkdir(parents=True)
    times = np.arange(0.0, spec.duration + 1e-9, 1.0 / FPS)
    for i, t in enumerate(times):
        q = float(np.interp(spec.progress(float(t)), x, qs))
        (folder / f"frame_{i:03d}.png").write_bytes(encode_png(blend(q)))
    (folder / "clip.json").write_text(json.dumps({"halfway": spec.halfway, "done": spec.done}))
    return times.tolist()


@pytest.fixture(scope="module")
def studio(tmp_path_factory: pytest.TempPathFactory):
    import viser

    from studio.app.server import build_app
    from studio.models import create_scorer
    from studio.project.clips import ClipEntry
    from studio.sim.clips import clip_specs

    root = tmp_path_factory.mktemp("app-continuous") / "door"
    project = create_clips_project(root, start="closed", end="open", model="tiny:itr")
    project.settings.update({"n_frames": 10, "n_rand": 1, "max_shift": 0.0, "folder_fps": FPS})
    scorer = create_scorer("tiny:itr")
    qs, x = warp(scorer, project.prompts())
    specs = clip_specs(5, "door", seed=5, fps=FPS)
    for spec in specs[:3]:  # tuned on: in the project before the app opens
        write_clip(root / "clips" / spec.name, spec, qs, x)
        project.add_clip(ClipEntry(spec.name, f"clips/{spec.name}", "opt", fps=FPS, halfway=spec.halfway))
    for spec in specs[3:]:  # held out: added in the app
        write_clip(root / "clips" / spec.name, spec, qs, x)
    project.save()
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    app = build_app(server, root, robot=False)
    yield app, {type(p).__name__: p for p in app.panels}, specs
    server.stop()


def finish(app, slot: str, state: str = "done"):
    job = app.state.jobs.get(slot)
    assert job is not None, f"no {slot} job started"
    assert job.wait(120), f"{slot} job did not finish"
    assert job.status.state == state, job.status.error
    return job


def test_a_continuous_project_gets_the_clip_tabs_and_the_discrete_ones_are_left_alone(studio) -> None:
    app, panels, _ = studio
    assert list(panels) == ["ClipsPanel", "ClipsTuningPanel", "ClipsResultsPanel", "ClipsExportPanel"]
    assert app.state.project is None  # no discrete panel sees the clips
    clips = panels["ClipsPanel"]
    assert "data-clips='3'" in clips.table.content and clips.pick.value == "door-5-00"
    assert "Not scored yet" in clips.plot_md.content and not clips.plot.visible


def test_clips_to_score_to_tune_to_results_to_export_to_the_runtime(studio) -> None:
    from studio.runtime import Recognizer
    from studio.runtime.progress import ProgressTracker
    from studio.tuning import clips as tc

    app, panels, specs = studio
    clips, tuning = panels["ClipsPanel"], panels["ClipsTuningPanel"]
    # add the held-out clips in the Clips tab, as a person types them
    for spec in specs[3:]:
        clips.source.value = f"clips/{spec.name}"
        clips.add_split.value = "eval"
        clips.add_half.value = f"{spec.halfway:.4f}"
        clips._add(CLICK)
    project = load_clips_project(app.clips.project.root)  # on disk, as `studio clips` reads it
    assert [c.split for c in project.clips] == ["opt"] * 3 + ["eval"] * 2
    assert project.clips[-1].halfway == pytest.approx(specs[-1].halfway, abs=1e-4)
    assert "data-clips='5'" in clips.table.content and clips.pick.value == specs[-1].name
    clips.source.value = "/etc"  # outside what the server may read: refused, nothing added
    clips._add(CLICK)
    assert len(app.clips.project.clips) == 5

    # score: the current clip's plot with its frames as thumbnails under the time axis
    tuning._score(CLICK)
    finish(app, "clip-scores")
    assert clips.plot.visible
    fig = clips.plot.figure
    assert len(fig.layout.images) == 10  # one thumbnail per sampled frame
    assert fig.data[0].customdata == tuple(range(10)) and "fitted sigmoid" in [t.name for t in fig.data]
    notes = {a.text for a in fig.layout.annotations}
    assert {
        "halfway (fit)",
        "halfway (labelled)",
        "done (labelled)",
    } <= notes  # done: from the clip's clip.json
    clips.frame.value = 5
    clips._show_frame()
    assert clips.image.label.startswith("frame 5 · t = ")

    # tune: a short GA, live weight bars and the fit error, the run saved as `studio clips tune` saves it
    tuning.population.value = 40
    tuning.generations.value = 30
    tuning._start(CLICK)
    run = finish(app, "clip-tuning").result
    saved = tc.load_run(tc.run_path(project.root, "tiny:itr"))
    assert saved["settings"]["opt"]["weights"] == run["settings"]["opt"]["weights"]
    assert saved["n_opt"] == 3 and saved["n_eval"] == 2
    assert len(tuning.plot.data[0]) == 31  # generation 0 and 30 more
    shown = [float(v) for v in tuning.bars.content.split("data-weights='")[1].split("'")[0].split(",")]
    assert shown == pytest.approx(run["settings"]["opt"]["weights"], abs=1e-6)
    assert "mean fit error" in tuning.live_md.content and "random weights" in tuning.live_md.content
    assert (
        "OPT weights" in clips.plot.figure.layout.title.text
        and "OPT (the latest run's" in clips.plot_md.content
    )

    # results: OPT / ONE / ALL and the held-out clips' curves with the fitted and labelled times
    results = panels["ClipsResultsPanel"]
    for name in ("opt", "one", "all"):
        assert f"data-setting='{name}'" in results.table.content
    shown_figs = [f for f in results.figures if f.visible]
    assert len(shown_figs) == 2
    notes = [a.text for a in shown_figs[0].figure.layout.annotations]
    assert {"halfway (fit)", "halfway (labelled)", "done (fit)", "done (labelled)"} <= set(notes)

    # export OPT, then the runtime on a held-out clip's every frame: `done` within the stated tolerance
    export = panels["ClipsExportPanel"]
    export.setting.value = "OPT (the GA's weights)"
    export._start(CLICK)
    out = finish(app, "clip-export").result
    assert out.path == project.root / "exports" / "door-opt.json" and out.path.read_text() == out.text
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # random weights: said, and known here
        recognizer = Recognizer.load(out.path)
    for spec in specs[4:]:  # the last held-out clip, every frame at 6 fps (not only the 10 sampled)
        tracker = ProgressTracker.for_recognizer(recognizer)
        progress = []
        for frame in sorted((project.root / "clips" / spec.name).glob("frame_*.png")):
            t = int(frame.stem.split("_")[1]) / FPS
            progress.append(tracker.update(t, recognizer.predict(str(frame)).level).progress)
        done = tracker.event_time("done")
        assert done is not None and abs(done - spec.done) <= DONE_TOLERANCE_S, (spec.name, done, spec.done)
        assert progress[0] < 0.2 and progress[-1] > 0.8


def test_the_shipped_continuous_project_opens_in_the_app_with_no_clips_yet() -> None:
    """`studio serve projects/door_opening`: its tabs, an empty clip list, the simulator's clips offered."""
    import viser

    from studio.app.server import build_app

    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        app = build_app(server, "door_opening", robot=False)
        panels = {type(p).__name__: p for p in app.panels}
        clips, tuning, export = panels["ClipsPanel"], panels["ClipsTuningPanel"], panels["ClipsExportPanel"]
        assert app.clips.project.name == "door_opening" and "data-clips='0'" in clips.table.content
        assert clips.pick.value == "(no clips yet)" and clips.save_btn.disabled
        assert tuning.score_btn.disabled and tuning.run_btn.disabled  # nothing to score or tune yet
        export.setting.value = "ALL (equal weights)"
        export.show()
        assert not export.export_btn.disabled and "ALL needs none" in export.run_md.content
        export.setting.value = "OPT (the GA's weights)"
        export.show()
        assert export.export_btn.disabled  # OPT needs a run
    finally:
        server.stop()


def test_the_clips_tab_renders_labelled_simulator_clips_into_the_project(tmp_path) -> None:
    import viser

    from studio.app.server import build_app

    root = tmp_path / "lamp"
    create_clips_project(root, start="dark", end="lit", model="tiny:itr")
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        app = build_app(server, root, robot=False)
        clips = next(p for p in app.panels if type(p).__name__ == "ClipsPanel")
        clips.sim_change.value = "light"
        clips.sim_opt.value, clips.sim_eval.value, clips.sim_fps.value = 1, 1, 1.0
        clips._render(CLICK)
        finish(app, "clip-sim")
        project = load_clips_project(root)
        assert [c.split for c in project.clips] == ["opt", "eval"]
        first = project.clips[0]
        meta = json.loads((root / first.source / "clip.json").read_text())
        assert first.halfway == pytest.approx(meta["halfway"]) and first.fps == 1.0
        assert len(list((root / first.source).glob("frame_*.png"))) == 6  # 5 s at 1 fps
        assert "data-clips='2'" in clips.table.content and clips.pick.value == first.name
        clips._render(CLICK)  # the same seed again: refused, nothing added
        assert app.state.jobs.get("clip-sim").wait(60)
        assert app.state.jobs.get("clip-sim").status.state == "failed"
        assert "choose another seed" in app.state.jobs.get("clip-sim").status.error
        assert len(load_clips_project(root).clips) == 2
    finally:
        server.stop()


def test_a_video_uploaded_in_the_clips_tab_becomes_a_clip_and_a_bad_one_leaves_nothing(tmp_path) -> None:
    import viser

    from studio.app.server import build_app
    from tests.fixtures_robot import write_video

    root = tmp_path / "pot"
    create_clips_project(root, start="cold", end="boiling", model="tiny:itr")
    video = write_video(tmp_path / "boil 1.avi", [blend(q) for q in np.linspace(0, 1, 12)])
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        app = build_app(server, root, robot=False)
        clips = next(p for p in app.panels if type(p).__name__ == "ClipsPanel")
        clips.add_split.value, clips.add_half.value = "eval", "0.6"
        upload = types.SimpleNamespace
        entry = clips._uploaded(None, upload(name="boil 1.avi", content=video.read_bytes()))
        assert entry is not None and entry.name == "boil_1" and entry.source == "clips/boil_1.avi"
        project = load_clips_project(root)
        assert [(c.name, c.split, c.halfway) for c in project.clips] == [("boil_1", "eval", 0.6)]
        assert (root / "clips" / "boil_1.avi").read_bytes() == video.read_bytes()
        assert clips._uploaded(None, upload(name="notes.txt", content=b"hello")) is None  # not a video
        assert clips._uploaded(None, upload(name="broken.mp4", content=b"\0" * 64)) is None  # no frame in it
        assert (
            clips._uploaded(None, upload(name="boil 1.avi", content=video.read_bytes())) is None
        )  # there already
        assert sorted(p.name for p in (root / "clips").iterdir()) == ["boil_1.avi"]
        assert len(load_clips_project(root).clips) == 1
        # no run yet: ALL exports from the templates alone, OPT is refused by the button
        export = next(p for p in app.panels if type(p).__name__ == "ClipsExportPanel")
        export.setting.value = "OPT (the GA's weights)"
        export.show()
        assert export.export_btn.disabled
        export.setting.value = "ALL (equal weights)"
        export.show()
        export._start(CLICK)
        out = finish(app, "clip-export").result
        doc = json.loads(out.path.read_text())
        assert out.path.name == "pot-all.json" and doc["form"] == "continuous"
        assert doc["model_card"]["setting"] == "all" and doc["states"] == {"start": "cold", "end": "boiling"}
    finally:
        server.stop()


def test_picking_and_trimming_a_clip_in_the_clips_tab(studio) -> None:
    """Runs after the pipeline test (module order): the clips are scored."""
    app, panels, specs = studio
    clips = panels["ClipsPanel"]
    if not app.clips.scored:  # run alone (-k)
        panels["ClipsTuningPanel"]._score(CLICK)
        finish(app, "clip-scores")
    name = specs[1].name
    clips.pick.value = name
    clips._picked(CLICK)
    assert app.clips.current == name and clips.plot.figure.layout.title.text.startswith(name)
    clips.start.value, clips.end.value = "abc", ""
    clips._save(CLICK)  # refused: nothing changes
    assert load_clips_project(app.clips.project.root).clip(name).start is None
    clips.start.value, clips.end.value, clips.halfway.value = "0.5", "4.5", "2.25"
    clips._save(CLICK)
    saved = load_clips_project(app.clips.project.root).clip(name)
    assert (saved.start, saved.end, saved.halfway) == (0.5, 4.5, 2.25)
    assert name not in app.clips.scored and not clips.plot.visible  # other frames now: scored again
    assert (
        f"<tr data-clip='{name}' style='font-weight:bold;background:#eef4ff'><td>{name}</td><td>opt</td>"
        in (clips.table.content)
    )
    panels["ClipsTuningPanel"]._score(CLICK)
    finish(app, "clip-scores")
    times = app.clips.scored[name].times
    assert times[0] >= 0.5 - 1e-9 and times[-1] <= 4.5 + 1e-9 and clips.plot.visible


def test_the_discrete_apps_project_tab_says_how_to_open_a_continuous_project() -> None:
    from studio.app import actions
    from studio.app.state import AppState
    from studio.project.format import ProjectError

    with pytest.raises(ProjectError, match="open it in the app with `studio serve` on its folder"):
        actions.open_folder(AppState(), "door_opening")


def test_stop_keeps_the_best_weights_so_far_and_saves_the_run_as_stopped(studio) -> None:
    import time

    from studio.tuning import clips as tc

    app, panels, _ = studio
    tuning = panels["ClipsTuningPanel"]
    tuning.engine.value = "deap"
    tuning.population.value, tuning.generations.value = 30, 5000
    tuning._start(CLICK)
    live = app.clips.live
    deadline = time.monotonic() + 60
    while len(live.rows) < 3 and time.monotonic() < deadline:
        time.sleep(0.05)
    app.state.jobs.stop("clip-tuning")  # what the Stop button does
    run = finish(app, "clip-tuning", "stopped").result
    assert run["ga"]["stopped"] and 3 <= run["ga"]["generations_run"] < 5000
    assert tc.load_run(tc.run_path(app.clips.project.root, "tiny:itr"))["ga"]["stopped"]
    assert "stopped early" in tuning.live_md.content
    best_seen = min(best for _, best, _ in live.rows)
    assert -run["ga"]["best_fitness"] == pytest.approx(best_seen, rel=1e-6)
    assert "(stopped early)" in panels["ClipsResultsPanel"].summary.content


def test_choosing_another_model_shows_its_own_run_and_scores_and_refuses_a_vqa_model(tmp_path) -> None:
    from studio.app import clips_work as cw
    from studio.project.format import ProjectError

    root = tmp_path / "door"
    create_clips_project(root, start="closed", end="open", model="tiny:itr")
    cs = cw.open_clips(root)
    cs.scored, cs.scored_model = {"x": None}, "tiny:itr"
    cs.run = {"stale": True}
    with pytest.raises(ProjectError, match="not an ITR model"):
        cw.choose_model(cs, "tiny:vqa")
    assert cs.model == "tiny:itr" and cs.scored  # unchanged
    cw.choose_model(cs, "openclip:ViT-B-32/openai")
    assert cs.model == "openclip:ViT-B-32/openai" and cs.scored == {} and cs.run is None
    cw.choose_model(cs, "tiny:itr")
    assert cs.work_model is None and cs.model == "tiny:itr"
