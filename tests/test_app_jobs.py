"""The app's background work without a browser: jobs (progress, time left, stop, errors, one per slot, throttled
reports), the GA's live record, and the Scores / Tuning / Results / Export tabs on a real viser server with the
real tiny:itr model, checked against the CLI's own modules (runs on disk, studio.tuning.pipeline, studio.runtime)."""

from __future__ import annotations

import json
import math
import threading
import time
import types
from pathlib import Path

import numpy as np
import pytest

from studio.app.jobs import Job, JobBusy, Jobs, JobStatus, JobStopped, Throttle, describe
from studio.app.tuning_live import LiveRun
from studio.imageio import encode_png
from studio.project import create_project
from studio.tuning.objective import Problem
from tests.workers import free_port


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


# --- jobs ---------------------------------------------------------------------------------------------------------


def test_throttle_lets_one_through_per_interval() -> None:
    clock = FakeClock()
    th = Throttle(0.2, clock)
    seen = []
    for _ in range(100):  # 100 calls over 1 s of fake time
        seen.append(th.due())
        clock.t += 0.01
    assert seen[0] is True
    assert sum(seen) == 5


def test_eta_from_the_rate_since_the_phase_began() -> None:
    st = JobStatus("s", "t", state="running", done=25, total=100, started=0.0, counting_since=10.0)
    assert st.eta(now=15.0) == pytest.approx(15.0)  # 25 in 5 s → 75 more in 15 s
    assert st.fraction == 0.25
    assert "about 15 s left" in describe(st, "steps", now=15.0)
    assert JobStatus("s", "t", state="running", done=0, total=100, counting_since=1.0).eta(now=5.0) is None
    assert JobStatus("s", "t", state="done", done=100, total=100).eta() is None


def test_job_reports_are_throttled_but_the_last_always_goes_out() -> None:
    clock = FakeClock()
    calls: list[JobStatus] = []
    go = threading.Event()

    def work(job: Job) -> str:
        go.wait(5)
        job.phase("counting", total=1000)
        for i in range(1, 1001):
            clock.t += 0.001  # 1000 steps in 1 s of fake time
            job.advance(i, 1000)
            job.report()
        return "result"

    job = Job("s", "count", work, lambda j: calls.append(j.status), throttle=Throttle(0.2, clock))
    job.start()
    go.set()
    assert job.wait(10)
    assert job.result == "result" and job.status.state == "done"
    assert calls[-1].state == "done"
    # phase + a few throttled reports + the last: far fewer than the 1000 steps
    assert 3 <= len(calls) <= 12, len(calls)


def test_stop_ends_work_through_progress_and_keeps_its_state() -> None:
    started = threading.Event()
    done_before_stop = []

    def work(job: Job) -> None:
        for i in range(10_000):
            job.progress(i, 10_000)
            if i == 10:
                started.set()
            done_before_stop.append(i)
            time.sleep(0.001)

    job = Job("s", "slow", work)
    job.start()
    assert started.wait(10)
    job.stop()
    assert job.wait(10)
    assert job.status.state == "stopped" and job.status.stop_requested
    assert len(done_before_stop) < 10_000
    with pytest.raises(JobStopped):
        job.check_stop()


def test_failures_say_why() -> None:
    def bad(job: Job) -> None:
        raise ValueError("project 'p' has no images")

    job = Job("s", "scoring", bad).start()
    assert job.wait(10)
    assert job.status.state == "failed"
    assert job.status.error == "project 'p' has no images"
    assert describe(job.status) == "scoring: failed — project 'p' has no images"


def test_one_job_per_slot_and_exclusive_slots() -> None:
    jobs = Jobs()
    release = threading.Event()
    jobs.start("tuning", "GA (fast) with tiny:itr", lambda job: release.wait(10))
    with pytest.raises(JobBusy, match="GA \\(fast\\) with tiny:itr is still running"):
        jobs.start("tuning", "another GA", lambda job: None)
    with pytest.raises(JobBusy):
        jobs.start("scores", "scoring", lambda job: None, exclusive_with=("tuning",))
    other = jobs.start("results", "evaluating", lambda job: 42)  # another slot runs meanwhile
    assert other.wait(10) and other.result == 42
    release.set()
    assert jobs.get("tuning").wait(10)
    assert jobs.start("tuning", "next GA", lambda job: 1).wait(10)


# --- the GA's live record -----------------------------------------------------------------------------------------


def test_live_run_records_accuracies_of_the_best_weights(tmp_path: Path) -> None:
    b = np.array([[0.3, 0.1], [0.1, 0.3], [0.3, 0.1], [0.1, 0.3]])
    labels = np.array([1, -1, 1, -1])
    opt = Problem.itr(b, labels, [1, -1], [0, 0])
    ev = Problem.itr(b[:2], labels[:2], [1, -1], [0, 0])
    live = LiveRun(tmp_path, "tiny:itr", "fast", 0, 10, 3)
    live.record(0, 1.0, 0.5, np.array([0.0, 1.0]), opt, ev)  # says −1 for every image: half right
    live.record(1, -math.inf, math.nan, np.array([0.0, 1.0]), opt, ev)
    live.record(2, 4.2, 3.0, np.array([0.5, 0.5]), opt, ev)  # all right
    x, best, mean, acc_opt, acc_eval = live.series()
    assert x.tolist() == [0, 1, 2]
    assert best.tolist() == [1.0, 1.0, 4.2]  # −inf carried over from the generation before
    assert mean.tolist() == [0.5, 0.5, 3.0]
    assert acc_opt.tolist() == [50.0, 50.0, 100.0]
    assert acc_eval.tolist() == [50.0, 50.0, 100.0]
    assert live.weights().tolist() == [0.5, 0.5]


# --- the tabs on a real viser server ------------------------------------------------------------------------------


def png(seed: int) -> bytes:
    rng = np.random.default_rng(seed)
    img = np.broadcast_to(rng.integers(0, 255, 3, dtype=np.uint8), (40, 48, 3)).copy()
    img[:20, :24] = rng.integers(0, 255, (20, 24, 3), dtype=np.uint8)
    return encode_png(img)


@pytest.fixture(scope="module")
def studio(tmp_path_factory: pytest.TempPathFactory):
    import viser

    from studio.app.server import build_app

    root = tmp_path_factory.mktemp("app-jobs") / "doors"
    project = create_project(root, positive="open", negative="closed", template="room", model="tiny:itr")
    for i in range(8):
        project.add_image(png(500 + i), f"d{i}.png", 1 if i % 2 == 0 else -1, "opt" if i < 6 else "eval")
    project.add_image(png(600), "unlabelled.png", None, "opt")
    project.save()
    port = free_port()  # this xdist worker's own (tests/workers.py)
    server = viser.ViserServer(host="127.0.0.1", port=port, verbose=False)
    app = build_app(server, project.root, robot=False)
    yield app, {type(p).__name__: p for p in app.panels}
    server.stop()


CLICK = types.SimpleNamespace(client=None)


def finish(app, slot: str):
    job = app.state.jobs.get(slot)
    assert job is not None, f"no {slot} job started"
    assert job.wait(120), f"{slot} job did not finish"
    assert job.status.state in ("done", "stopped"), job.status.error
    return job


def test_scoring_computes_once_then_costs_nothing(studio) -> None:
    app, panels = studio
    scores = panels["ScoresPanel"]
    scores._start(CLICK)
    first = finish(app, "scores").result
    assert first.n_images == 9 and first.n_prompts == 20  # the unlabelled image is scored too
    assert first.computed > 0
    assert scores.view.bar.value == 100.0
    # the heatmap is drawn by the job's final report: a real plot, there once the job is done
    assert scores.heat_plot is not None and scores.heat_plot.visible
    assert "9 images (rows: 4 open, 4 closed, 1 unlabelled)" in scores.heat_md.content
    scores._start(CLICK)
    second = finish(app, "scores").result
    assert second.computed == 0
    assert "Everything was in the cache" in scores.view.status.content
    assert "mean nothing" in scores.view.status.content


def test_a_stopped_and_resumed_score_reads_no_cache_in_its_final_report(studio, monkeypatch) -> None:
    """The report that says "done" only draws: the buttons come back with it, not after a cache read."""
    from studio.scoring import scores as scores_module

    app, panels = studio
    scores = panels["ScoresPanel"]
    reporting = threading.local()
    real_show, real_compute = scores._show, scores_module.compute_scores

    def show(job, client):
        reporting.on = job.status.state != "running"
        try:
            real_show(job, client)
        finally:
            reporting.on = False

    def compute(*args, **kw):
        assert not getattr(reporting, "on", False), "the final report read the score cache"
        return real_compute(*args, **kw)

    monkeypatch.setattr(scores, "_show", show)
    monkeypatch.setattr(scores_module, "compute_scores", compute)
    scores._start(CLICK)
    app.state.jobs.stop("scores")  # Stop, at once
    assert finish(app, "scores").status.state in ("stopped", "done")
    scores._start(CLICK)  # and resume
    job = finish(app, "scores")
    assert job.status.state == "done"
    assert not scores.start_btn.disabled and scores.stop_btn.disabled  # usable as "done" shows
    assert scores.heat_plot is not None and scores.heat_plot.visible


def test_a_fast_run_shows_its_whole_history_and_is_saved_as_studio_tune_saves(studio) -> None:
    from studio.tuning.runs import latest_run

    app, panels = studio
    tuning = panels["TuningPanel"]
    tuning.engine.value = "fast"
    tuning.population.value = 60
    tuning.generations.value = 150
    tuning._start(CLICK)
    job = finish(app, "tuning")
    run = job.result
    assert latest_run(app.state.project, "tiny:itr").path == run.path
    data = tuning.plot.data
    assert len(data) == 5 and len(data[0]) == 151  # generation 0 and 150 more: the whole history
    assert data[1].tolist() == pytest.approx([b for _, b, _ in run.history])
    bars = tuning.bars.content
    assert "data-generation='150'" in bars
    shown = [float(v) for v in bars.split("data-weights='")[1].split("'")[0].split(",")]
    assert shown == pytest.approx(run.weights["opt"], abs=1e-6)
    assert "not for deciding when to stop" in tuning.live_md.content
    assert str(run.path) in tuning.live_md.content


def test_stop_keeps_the_best_of_the_history(studio) -> None:
    from studio.models import create_scorer
    from studio.tuning.pipeline import collect
    from studio.tuning.runs import load_run

    app, panels = studio
    tuning = panels["TuningPanel"]
    tuning.engine.value = "deap"
    tuning.population.value = 100
    tuning.generations.value = 5000
    tuning._start(CLICK)
    live = app.state.live
    deadline = time.monotonic() + 60
    while live.generation < 5 and time.monotonic() < deadline:
        time.sleep(0.05)
    app.state.jobs.stop("tuning")  # what the Stop button does
    job = finish(app, "tuning")
    assert job.status.state == "stopped"
    run = load_run(job.result.path)
    assert run.stopped and 5 <= run.generations_run < 5000
    best_seen = max(b for _, b, _ in run.history)
    data = collect(app.state.project, create_scorer("tiny:itr"))
    assert float(data.opt.fitness(run.weights["opt"][None])[0]) == pytest.approx(best_seen, abs=1e-9)
    assert "stopped early" in tuning.live_md.content


def pick_run(export, path) -> None:
    """Choose a run in the Export tab's picker, as a browser's pick does."""
    export._show_run()
    export.run_pick.value = next(label for label, c in export.choices.items() if c.path == path)
    assert export.chosen_run().path == path


def test_export_takes_the_best_finished_run_and_names_it_in_the_card(studio) -> None:
    """Issue 31: a stopped run saved after a finished one was exported instead of it."""
    import dataclasses

    from studio.tuning.runs import latest_run, list_runs, load_run, save_run

    app, panels = studio
    export = panels["ExportPanel"]
    finished = [r for r in map(load_run, list_runs(app.state.project, "tiny:itr")) if not r.stopped]
    if not finished:  # run alone (-k): tune first
        panels["TuningPanel"]._start(CLICK)
        finish(app, "tuning")
    stopped = dataclasses.replace(
        latest_run(app.state.project, "tiny:itr"), stopped=True, created="", path=None
    )
    stopped.accuracies = {
        s: {"opt": 1.0, "eval": 1.0} for s in stopped.accuracies
    }  # looks better, but stopped
    save_run(app.state.project, stopped)
    export._show_run()
    assert latest_run(app.state.project, "tiny:itr").path == stopped.path
    assert export.chosen_run().run.stopped is False
    assert "the best finished run" in export.run_md.content
    assert any("stopped" in option for option in export.run_pick.options)
    export.setting.value = "OPT (the GA's weights)"
    export._start(CLICK)
    out = finish(app, "export").result
    chosen = export.choices[export.run_pick.value].path
    assert json.loads(out.text)["model_card"]["tuning"]["run_file"] == chosen.name
    assert not load_run(chosen).stopped and chosen != stopped.path
    assert (
        f"from run {chosen.name}" in export.summary.content
        and "white-space: pre-wrap" in export.summary.content
    )
    pick_run(export, stopped.path)  # chosen by hand: that one is exported
    assert "the run you chose" in export.run_md.content
    export._start(CLICK)
    out = finish(app, "export").result
    assert json.loads(out.text)["model_card"]["tuning"]["run_file"] == stopped.path.name


def test_results_and_export_agree_with_the_runtime(studio) -> None:
    from studio.models import create_scorer
    from studio.runtime import Recognizer
    from studio.tuning.pipeline import collect
    from studio.tuning.runs import latest_run

    app, panels = studio
    results, export = panels["ResultsPanel"], panels["ExportPanel"]
    if latest_run(app.state.project, "tiny:itr") is None:  # run alone (-k): tune first
        panels["TuningPanel"]._start(CLICK)
        finish(app, "tuning")
    run = latest_run(app.state.project, "tiny:itr")
    results.evaluate(None)
    deadline = time.monotonic() + 120
    while not (results.results is not None and results.results.run.path == run.path):
        finish(app, "results")  # a save during an evaluation queues one more; wait for the latest run's
        assert time.monotonic() < deadline, "the Results tab never showed the latest run"
        time.sleep(0.05)
    r = results.results
    table = results.table.content
    wrong = sorted({i for s in r.wrong for split in r.wrong[s] for i in r.wrong[s][split]})
    assert list(results.open_wrong.options) == (wrong or ["(none)"])
    if wrong:  # a wrong image opens in the Label tab: the cursor is on it
        from studio.app import labelling_actions

        results.open_wrong.value = wrong[-1]
        results._open_wrong(CLICK)
        assert labelling_actions.current(app.state).file == wrong[-1]
    assert "RANDOM weights" in table and "3-fold CV" in table and "LogReg" in table
    from studio.app.labelling_panel import run_note

    labelled = next(e for e in app.state.project.images if e.label is not None and e.split == "opt")
    assert app.state.results is r and "last run: " in run_note(
        app.state, labelled
    )  # the Label tab shows p, verdict
    unlabelled = next(e for e in app.state.project.images if e.label is None)
    # the unlabelled image carries p too (issue 31: "least sure first" ranks the pool), with no ✓ or ✗
    note = run_note(app.state, unlabelled)
    assert unlabelled.file in r.verdict and "last run: " in note and "✓" not in note and "✗" not in note
    from studio.app import grid as g

    verdicts = g.Verdicts(dict(r.p), dict(r.verdict))
    ranked = g.arrange(app.state.project.images, "least sure first (p near 0.5)", "unlabelled", verdicts)
    assert [e.file for e in ranked] == [unlabelled.file]
    assert "✓" not in g.caption(unlabelled, {1: "open", -1: "closed", None: "unlabelled"}, verdicts)

    export.setting.value = "ALL (equal weights)"
    pick_run(export, run.path)  # the run the Results tab shows (the default is the best finished one)
    export._start(CLICK)
    out = finish(app, "export").result
    assert out.path == app.state.project.root / "exports" / "doors-tiny-itr-all.json"
    assert out.path.read_text(encoding="utf-8") == out.text
    doc = json.loads(out.text)
    assert [p["weight"] for p in doc["prompts"]] == pytest.approx(run.weights["all"])

    recognizer = Recognizer.load(out.path)
    data = collect(app.state.project, create_scorer("tiny:itr"))
    assert doc["calibration"] == r.evaluation.calibration["all"]["calibration"]  # same folds, same fit
    assert doc["abstain"] == r.evaluation.calibration["all"]["abstain"]
    for split, problem, ids in (("opt", data.opt, data.opt_ids), ("eval", data.eval, data.eval_ids)):
        got = [p.label for p in recognizer.predict_batch([app.state.project.images_dir / i for i in ids])]
        before_band = problem.predict(run.weights["all"])[0].tolist()
        assert [g for g in got if g != 0] == [b for g, b in zip(got, before_band, strict=True) if g != 0]
        wrong = [i for i, g, y in zip(ids, got, problem.labels, strict=True) if g != y]
        assert wrong == r.wrong["all"][split]  # the thumbnails of the Results tab: unsure counts as wrong
        acc = float(np.mean(np.array(before_band) == problem.labels))
        assert r.evaluation.accuracy["all"][split] == pytest.approx(acc)
    charts = results.charts
    assert charts.reliability.visible and charts.risk.visible and "Unsure band" in charts.caption.content
    assert "doors-tiny-itr-all.json" in export.files.content
    assert out.onnx_path is None

    export.onnx.value = True  # the Export tab offers the ONNX image tower too (studio export --onnx)
    export._start(CLICK)
    out = finish(app, "export").result
    assert out.onnx_path == out.path.with_suffix(".onnx") and out.onnx_path.is_file()
    assert json.loads(out.text)["onnx"]["file"] == out.onnx_path.name
    assert Recognizer.load(out.path, backend="onnx").predict(
        app.state.project.images_dir / "d0.png"
    ).label in (-1, 0, 1)
    assert "doors-tiny-itr-all.onnx" in export.files.content
    export.onnx.value = False

    results.sort.value = "OPT weight, high first"
    results._show_weights()  # what the dropdown's callback does
    rows = [line.split(" | ") for line in results.weights_md.content.splitlines()[2:]]
    opt = [float(cells[4]) for cells in rows]
    assert opt == sorted(opt, reverse=True) and len(rows) == len(run.prompts)
    top = int(rows[0][0].strip("| "))
    assert rows[0][2] == run.prompts[top - 1].text  # the prompt text beside its weight
    assert opt[0] == pytest.approx(run.weights["opt"].max(), abs=5e-4)


def test_results_never_say_no_run_while_one_is_evaluated(studio) -> None:
    from studio.tuning.runs import latest_run

    app, panels = studio
    results = panels["ResultsPanel"]
    if latest_run(app.state.project, "tiny:itr") is None:  # run alone (-k): tune first
        panels["TuningPanel"]._start(CLICK)
        finish(app, "tuning")
    if app.state.jobs.running("results"):
        finish(app, "results")
    app.state.work_model = "tiny:vqa"  # a model with no run here
    results.evaluate(None)
    assert "No tuning run of `tiny:vqa`" in results.table.content
    assert results.results is None, "no other model's table is left to warn about"
    app.state.work_model = None  # back to tiny:itr, which has a run: its evaluation starts
    results.evaluate(None)
    assert "No tuning run" not in results.table.content
    assert "Evaluating the latest run of `tiny:itr`" in results.table.content
    finish(app, "results")
    assert "RANDOM weights" in results.table.content


def test_one_reads_the_same_and_counts_the_same_prompts_in_the_app_and_the_cli(studio) -> None:
    """ONE is worded once (studio.tuning.ga.ONE_MEANS) and its "prompts used" is the same number in the Results tab and
    in `studio eval` on the same run: an ITR pair is two prompts in both."""
    import re
    import subprocess
    import sys

    from studio.tuning.ga import ONE_MEANS
    from studio.tuning.runs import latest_run

    app, panels = studio
    results, export = panels["ResultsPanel"], panels["ExportPanel"]
    if latest_run(app.state.project, "tiny:itr") is None:
        panels["TuningPanel"]._start(CLICK)
        finish(app, "tuning")
    run = latest_run(app.state.project, "tiny:itr")
    results.evaluate(None)
    deadline = time.monotonic() + 120
    while not (results.results is not None and results.results.run.path == run.path):
        finish(app, "results")
        assert time.monotonic() < deadline, "the Results tab never showed the latest run"
        time.sleep(0.05)
    table = results.table.content
    app_row = next(line for line in table.splitlines() if line.startswith("| prompts used |"))
    app_used = [int(c) for c in app_row.strip("| ").split(" | ")[1:]]

    repo = Path(__file__).resolve().parents[1]
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "studio",
            "eval",
            str(app.state.project.root),
            "--folds",
            "3",
            "--no-progress",
        ],
        capture_output=True,
        text=True,
        cwd=repo,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    cli_row = next(line for line in out.stdout.splitlines() if line.startswith("prompts used"))
    cli_used = [int(c) for c in re.findall(r"\d+", cli_row)]
    assert app_used == cli_used
    assert app_used[1] == int(np.count_nonzero(np.asarray(run.weights["one"]) > 0)) == 2  # ITR: a +/− pair
    assert f"ONE: {ONE_MEANS} on D_opt" in table and f"ONE: {ONE_MEANS} on D_opt" in out.stdout
    assert any(ONE_MEANS in choice for choice in export.setting.options)


def test_the_fitness_charts_x_axis_fits_a_run_of_five_generations():
    from studio.app.tuning_panel import plotted

    x = np.arange(6.0)  # generation 0 and five more
    data, scales = plotted((x, *(np.ones(6) for _ in range(4))))
    assert scales["x"]["range"] == (0.0, 5.0) and len(data[0]) == 6
    one, scales = plotted(
        (np.zeros(1), *(np.ones(1) for _ in range(4)))
    )  # one row: still a line, not a point
    assert list(one[0]) == [0.0, 1.0] and scales["x"]["range"] == (0.0, 1.0)


def test_a_long_run_is_sent_to_the_chart_thinned_to_its_width_ending_at_its_last_generation():
    from studio.app.tuning_live import PLOT_POINTS
    from studio.app.tuning_panel import plotted

    n = 100_001  # generation 0 and 100 000 more: unthinned, 4 MB per redraw per tab
    x = np.arange(float(n))
    best = np.sqrt(x)
    data, scales = plotted((x, best, *(np.ones(n) for _ in range(3))))
    assert 0.9 * PLOT_POINTS <= len(data[0]) <= PLOT_POINTS and all(len(v) == len(data[0]) for v in data)
    assert data[0][0] == 0.0 and data[0][-1] == n - 1 and scales["x"]["range"] == (0.0, n - 1.0)
    assert np.all(np.diff(data[0]) > 0) and np.max(np.diff(data[0])) <= np.ceil((n - 1) / (PLOT_POINTS - 1))
    assert np.array_equal(data[1], np.sqrt(data[0])), (
        "each series thinned at the same rows as the generations"
    )
    whole, _ = plotted((x[:PLOT_POINTS], *(np.ones(PLOT_POINTS) for _ in range(4))))
    assert len(whole[0]) == PLOT_POINTS, "a run that fits is sent whole"


def test_a_non_finite_fitness_is_carried_from_the_generation_before():
    from studio.app.tuning_live import carry_forward

    inf, nan = np.inf, np.nan
    assert carry_forward(np.array([-inf, -inf, 1.0, -inf, nan, 2.0, inf])).tolist() == [1, 1, 1, 1, 1, 2, 2]
    assert carry_forward(np.array([-inf, nan])).tolist() == [0.0, 0.0]
    assert carry_forward(np.array([3.0])).tolist() == [3.0] and carry_forward(np.zeros(0)).size == 0
