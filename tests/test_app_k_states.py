"""A project of K = 3 states in the app, without a browser: keys 1 … K, buttons and bulk labels for every state,
auto split and counts per state — and a binary project exactly as before (keys 1 / 2 → +1 / −1)."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest

from studio.app import actions, balance, state_keys
from studio.app import labelling_actions as la
from studio.app.state import AppState
from studio.imageio import encode_png
from studio.project import ProjectError, create_project
from tests.test_app_state import studio_app
from tests.test_gui_guard import Client

STATES = ("red", "yellow", "green")


def _png(i: int) -> bytes:
    return encode_png(np.random.default_rng(i).integers(0, 256, (12, 16, 3), dtype=np.uint8))


def _k3(root: Path, n: int = 9, labelled: bool = False):
    project = create_project(
        root, positive=STATES[0], negative=STATES[1], more_states=list(STATES[2:]), model="tiny:itr"
    )
    for i in range(n):
        project.add_image(_png(i), f"i{i}.png", (i % 3) if labelled else None, "opt")
    project.save()
    return project


def _open(root: Path) -> AppState:
    s = AppState()
    actions.open_project(s, root)
    return s


def on_disk(state) -> dict[str, tuple]:
    data = json.loads((state.project.root / "labels.json").read_text())
    return {e["file"]: (e["label"], e["split"]) for e in data["images"]}


def test_keys_one_to_k_label_each_state_and_a_key_past_k_does_nothing(tmp_path):
    s = _open(_k3(tmp_path / "p").root)
    for key in ("1", "2", "3", "0"):
        la.label_key(s, key)
    assert [on_disk(s)[f"i{i}.png"][0] for i in range(4)] == [*STATES, None]
    before = on_disk(s)
    assert la.label_key(s, "4") is None and la.label_key(s, "x") is None
    assert on_disk(s) == before and la.current(s).file == "i4.png"  # nothing labelled, the cursor stays
    assert state_keys.keys_text(s.project) == "1 red · 2 yellow · 3 green · 0 unlabelled"
    assert state_keys.names(s.project) == (*STATES, "unlabelled")
    assert [state_keys.label_named(s.project, n) for n in (*STATES, "unlabelled", "blue")] == [
        0,
        1,
        2,
        None,
        ...,
    ]


def test_binary_keys_are_as_before(tmp_path):
    project = create_project(tmp_path / "b", positive="open", negative="closed")
    for i in range(3):
        project.add_image(_png(i), f"i{i}.png", None, "opt")
    project.save()
    s = _open(project.root)
    la.label_key(s, "1")
    la.label_key(s, "2")
    assert la.label_key(s, "3") is None
    assert [e.label for e in s.project.images] == [1, -1, None]
    assert state_keys.choices(s.project) == [(1, "open"), (-1, "closed")]
    assert state_keys.label_of_key(s.project, "0") is None


def test_bulk_label_to_the_third_state_is_one_undo_step(tmp_path):
    s = _open(_k3(tmp_path / "p").root)
    la.mark(s)
    la.move(s, 3)
    assert la.label_selection(s, state_keys.label_named(s.project, "green")) == 4
    assert [on_disk(s)[f"i{i}.png"][0] for i in range(5)] == ["green"] * 4 + [None]
    la.undo(s)
    assert all(label is None for label, _ in on_disk(s).values())


def test_auto_split_and_rebalance_per_state(tmp_path):
    s = _open(_k3(tmp_path / "p", n=12, labelled=True).root)
    assert la.auto_split(s, 2) == {"red": 2, "yellow": 2, "green": 2}
    c = s.project.counts()
    assert [c["opt"][n] for n in STATES] == [2, 2, 2] and [c["eval"][n] for n in STATES] == [2, 2, 2]
    assert s.project.balance_warning() is None
    with pytest.raises(ProjectError, match="only 4 red"):
        la.auto_split(s, 4)
    balance.rebalance(s.project, 3)
    c = s.project.counts()
    assert [c["opt"][n] for n in STATES] == [3, 3, 3]


def _wait(cond, what: str) -> None:
    for _ in range(400):
        if cond():
            return
        time.sleep(0.05)
    raise AssertionError(what)


def test_a_k3_project_on_a_real_server_shows_every_state(tmp_path):
    project = _k3(tmp_path / "p", n=6, labelled=True)
    with studio_app(project.root) as app:
        assert "red / yellow / green" in app.header.content and "2 green" in app.header.content
        images = next(p for p in app.panels if type(p).__name__ == "ImagesPanel")
        assert images.cards[0].label.options == (*STATES, "unlabelled")
        assert "| D_opt | 2 | 2 | 2 | 0 |" in images.counts.content
        labelling = next(p for p in app.panels if type(p).__name__ == "LabellingPanel")
        assert sorted(labelling._state_cmds) == ["3"]  # keys 1 and 2 are the binary ones, 3 is made for green
        client = Client(app.server.get_port())
        try:
            _wait(lambda: labelling.views, "the browser tab never connected")
            view = next(iter(labelling.views.values()))
            _wait(
                lambda: view.more_btns and view.more_btns[0].label == "green [3]", "the tab was never drawn"
            )
            assert view.range_label.options == (*STATES, "unlabelled")
            # the palette and the grid name the states: a label key's command, one grid filter per state
            assert [labelling._label_cmds[k].label for k in ("1", "2")] == [
                "Label red, next image",
                "Label yellow, next image",
            ]
            assert labelling._state_cmds["3"].label == "Label green, next image"
            _wait(lambda: images.grids, "the grid was never made")
            grid = next(iter(images.grids.values()))
            _wait(
                lambda: "labelled green" in grid.filter.options, "the grid's filters never named the states"
            )
            assert grid.filter.options[:5] == (
                "all",
                "unlabelled",
                "labelled red",
                "labelled yellow",
                "labelled green",
            )
            assert not {"positive", "negative"} & set(grid.filter.options)
            assert [b.label for b in view.more_btns] == ["green [3]"]
            assert (view.pos_btn.label, view.neg_btn.label) == ("✓ red [1]", "yellow [2]")  # i0 is red
            client.send(view.more_btns[0]._impl.uuid, {"value": True})  # the page's click on "green [3]"
            _wait(lambda: app.state.project.find("i0.png").label == 2, "the green button never labelled")
            _wait(lambda: la.current(app.state, view.client.client_id).file == "i1.png", "it never moved on")
        finally:
            client.ws.close()


def test_a_binary_project_on_a_real_server_has_no_state_key_past_two(tmp_path):
    project = create_project(tmp_path / "b", positive="on", negative="off", model="tiny:itr")
    project.add_image(_png(0), "a.png", 1, "opt")
    project.save()
    with studio_app(project.root) as app:
        labelling = next(p for p in app.panels if type(p).__name__ == "LabellingPanel")
        assert labelling._state_cmds == {}
        assert labelling._label_cmds["2"].label == "Label off, next image"
        images = next(p for p in app.panels if type(p).__name__ == "ImagesPanel")
        assert images.cards[0].label.options == ("on", "off", "unlabelled")
        assert "| | on (+1) | off (−1) | unlabelled |" in images.counts.content
        assert "D_opt: 1 on, 0 off" in app.header.content


def test_grid_sorts_and_filters_k_state_labels(tmp_path):
    from studio.app import grid as g

    s = _open(_k3(tmp_path / "p", n=6, labelled=True).root)
    s.project.set_label("i0.png", None)
    images, none = s.project.images, g.Verdicts()
    by_label = g.arrange(images, "label", "all", none, True)
    assert [e.label for e in by_label] == [0, 1, 1, 2, 2, None]
    assert [e.file for e in g.arrange(images, "upload order", "positive", none, True)] == ["i3.png"]
    assert [e.file for e in g.arrange(images, "upload order", "negative", none, True)] == ["i1.png", "i4.png"]
    states = state_keys.choices(s.project)
    assert g.grid_filters(states)[2:5] == ("labelled red", "labelled yellow", "labelled green")
    assert [e.file for e in g.arrange(images, "upload order", "labelled green", none, True, states)] == [
        "i2.png",
        "i5.png",
    ]
    with pytest.raises(ValueError, match="labelled red"):  # the error lists the project's own filters
        g.arrange(images, "upload order", "labelled blue", none, True, states)
    s.gallery.filter = "negative"
    assert [e.file for e in actions.visible_images(s)[0]] == ["i1.png", "i4.png"]
    tile = g.tile(images[2], None, "green", size=64, color=state_keys.colour(s.project, 2))
    assert state_keys.STATE_CSS[2] in tile and state_keys.colour(s.project, None) == "#8a8a8a"


# --- tune → results → export, K = 3, through the app's own actions ----------------------------------------------

COLOURS = {0: (220, 30, 30), 1: (230, 220, 30), 2: (30, 200, 40)}


def _light(root: Path, per_state_opt: int = 5, per_state_eval: int = 2):
    """A red / yellow / green project of flat coloured noise images, tiny:itr, both splits labelled."""
    project = _k3(root, n=0)
    project.itr_templates = ["{, a, the} [red, yellow, green] light", "a lamp glowing [red, yellow, green]"]
    project.vqa_templates = ["Is the light [red, yellow, green] ?"]
    rng = np.random.default_rng(0)
    n = 0
    for split, per in (("opt", per_state_opt), ("eval", per_state_eval)):
        for _ in range(per):
            for k, rgb in COLOURS.items():
                noise = rng.integers(-30, 30, (16, 16, 3))
                img = np.clip(np.array(rgb)[None, None] + noise, 0, 255).astype(np.uint8)
                project.add_image(encode_png(img), f"i{n:02d}.png", k, split)
                n += 1
    project.save()
    return project


def _tune(project):
    from studio.app import model_work as mw
    from studio.app.jobs import Job
    from studio.app.tuning_live import LiveRun
    from studio.tuning.ga import GASettings

    job = Job("t", "tuning", lambda j: None)
    live = LiveRun(project.root, "tiny:itr", "fast", 0, 8, 3)
    run = mw.run_ga(
        job,
        project,
        "tiny:itr",
        engine="fast",
        settings=GASettings(population=8, generations=3),
        seed=0,
        live=live,
    )
    return job, live, run


def test_tune_evaluate_export_k3_from_the_app_gives_a_state_of_three_with_probs(tmp_path):
    from studio.app import model_work as mw
    from studio.app.tuning_panel import weight_bars_html
    from studio.imageio import read_image
    from studio.runtime.predict import Recognizer

    project = _light(tmp_path / "light")
    job, live, run = _tune(project)
    assert {p.state for p in live.prompts} == {0, 1, 2}
    bars = weight_bars_html(live.prompts, live.weights(), live.generation, project.states)
    assert [bars.index(f">{n} <small") for n in STATES] == sorted(bars.index(f">{n} <small") for n in STATES)
    assert bars.count("studio-state-group") == 3
    assert bars == weight_bars_html(live.prompts, live.weights(), live.generation, project.states)
    binary_bars = weight_bars_html(live.prompts, live.weights(), live.generation)
    assert "studio-state-group" not in binary_bars  # no states given: the binary drawing, as before
    data = f"data-weights='{','.join(f'{w:.6f}' for w in live.weights())}'"
    assert data in bars and data in binary_bars  # the weights in prompt order either way

    res = mw.evaluate_latest(job, project, "tiny:itr", k=2)
    ev = res.evaluation
    assert ev.states == list(STATES)
    matrix = ev.confusion["opt"]["eval"]
    assert len(matrix) == 3 and all(len(row) == 4 for row in matrix) and sum(map(sum, matrix)) == 6
    assert res.unsure_mark == -1 and set(res.verdict.values()) <= {-1, 0, 1, 2}
    for split in (
        "opt",
        "eval",
    ):  # wrong: every image the recognizer does not name rightly, unsure among them
        ids = [e.file for e in project.images if e.split == split]
        right = {f for f in ids if res.verdict[f] == project.find(f).label}
        assert set(res.wrong["opt"][split]) == set(ids) - right
        assert set(res.unsure["opt"][split]) == {f for f in ids if res.verdict[f] == -1}

    out = mw.export(job, project, "tiny:itr", "opt")
    with pytest.warns(Warning, match="random weights"):
        recognizer = Recognizer.load(out.path)
    pred = recognizer.predict(read_image(project.root / "images" / "i02.png"))
    assert set(pred.probs) == set(STATES) and sum(pred.probs.values()) == pytest.approx(1.0)
    assert pred.state in (*STATES, "unsure") or pred.state.startswith("unsure")


def test_results_tab_plots_the_k3_confusion_matrix_and_frames_wrong_tiles_per_state(tmp_path):
    from studio.app.calibration_view import K_RELIABILITY_TITLE
    from studio.app.confusion_view import figure, pick

    project = _light(tmp_path / "light")
    _tune(project)
    with studio_app(project.root) as app:
        results = next(p for p in app.panels if type(p).__name__ == "ResultsPanel")
        _wait(lambda: results.results is not None, "the evaluation never finished")
        _wait(lambda: results.confusion.plot is not None, "no confusion plot")
        ev = results.results.evaluation
        split, matrix = pick(ev)
        assert split == "D_eval" and matrix == ev.confusion["opt"]["eval"]
        fig = results.confusion.plot.figure
        assert list(fig.data[0].x) == [*STATES, "unsure"] and list(fig.data[0].y) == list(STATES)
        assert [list(r) for r in fig.data[0].z] == matrix
        assert figure(matrix, list(STATES), split).to_json() == fig.to_json()
        assert "Confusion matrix" in results.confusion.caption.content and results.confusion.caption.visible
        wrong = results.results.wrong["opt"]["opt"] + results.results.wrong["opt"]["eval"]
        assert wrong, "tiny:itr's random weights get some wrong (seeded): the sheet has tiles to show"
        sheet = results.wrong_img[
            "opt"
        ].content  # the wrong / unsure tiles, framed in their true state's colour
        first = project.find(wrong[0])
        assert state_keys.STATE_CSS[first.label] in sheet and results.wrong_img["opt"].visible
        assert "wrong or unsure" in results.wrong_md["opt"].content
        # the calibration charts read the top state's probability (a (N, K) block drew nothing before); they are
        # drawn after the confusion plot and the wrong tiles (thumbnails: slow on a busy machine), so wait for them
        charts = results.charts
        _wait(lambda: charts.reliability.visible, "the calibration charts never showed")
        assert "D_eval" in charts.caption.content and "top state" in charts.caption.content
        assert charts.reliability.title == K_RELIABILITY_TITLE
        block = ev.calibration["opt"]
        probs, truth = np.asarray(block["eval"]["p"]), np.asarray(block["eval"]["labels"])
        top, right = probs.max(axis=1), np.where(probs.argmax(axis=1) == truth, 1, -1)
        h = float(block["abstain"]["half_width"])
        x, _, observed, band = charts.reliability.data
        # the unsure band is every top p up to ½ + h (the K-state rule), from 0, not ½ ± h
        assert band[x <= 0.5 + h].all() and not band[x > 0.5 + h + 1e-5].any()
        cov, err, _, _ = charts.risk.data
        # the error at full coverage is the share of images whose top state is wrong
        assert err[cov == 1.0][-1] == pytest.approx(float(np.mean(right < 0)))
        assert observed.min() >= 0.0 and len(top) == len(right)


def test_a_binary_results_tab_has_no_confusion_plot(tmp_path):
    from studio.app.confusion_view import pick
    from studio.tuning.evaluate import Evaluation

    assert pick(None) is None
    two = Evaluation.__new__(Evaluation)
    two.states, two.confusion = ["on", "off"], {"opt": {"opt": [[1, 0, 0], [0, 1, 0]], "eval": None}}
    assert pick(two) is None


def test_label_next_for_k3_is_the_smallest_top_two_margin(tmp_path):
    from studio.app import model_work as mw
    from studio.app.active_work import ActiveLoop
    from studio.app.jobs import Job
    from studio.scoring.scores import compute_scores
    from studio.tuning.objective import problem_from_scores

    project = _light(tmp_path / "light", per_state_opt=3, per_state_eval=1)
    pool = [e.file for e in project.images[::2]]
    for f in pool:
        project.set_label(f, None)
    project.save()
    scorer = mw.load_model(Job("t", "t", lambda j: None), "tiny:itr")
    loop = ActiveLoop()
    assert loop.retune(project, scorer) is not None
    best = loop.label_next(project, scorer)
    # the same ranking by hand: each state's weighted score, the top one's lead over the runner-up, smallest first
    entries = [project.find(f) for f in pool]
    scores = compute_scores(
        scorer, [(e.file, project.image_path(e)) for e in entries], project.prompts("itr")
    )
    problem = problem_from_scores(scores, np.zeros(len(pool), dtype=int), n_states=3)
    s = np.sort(problem.state_scores(loop.weights)[0], axis=1)
    lead = s[:, -1] - s[:, -2]
    assert best.image_id == pool[int(np.argmin(lead))]
    assert best.margin == pytest.approx(float(lead.min()))


def test_prompts_tab_expands_and_shows_k3_templates_per_state(tmp_path):
    project = _k3(tmp_path / "p", n=1)
    s = _open(project.root)
    s.drafts.pop("itr", None)
    prepared = actions.prepare_templates(s, "itr", "{a, the} [red, yellow, green] light")
    assert prepared.error is None and [p.state for p in prepared.prompts] == [0, 1, 2, 0, 1, 2]
    actions.commit_templates(s, prepared)
    assert s.project.templates("itr") == ["{a, the} [red, yellow, green] light"]
    prompts, _ = actions.preview(s, "itr")
    assert [p.state for p in prompts] == [0, 1, 2, 0, 1, 2]
    with studio_app(project.root) as app:
        view = next(p for p in app.panels if type(p).__name__ == "PromptsPanel").views["itr"]
        assert "6 prompts** · 2 red · 2 yellow · 2 green · 2 groups" in view.status.content
        rows = [
            r for r in view.preview.content.splitlines() if r.startswith("| red") or r.startswith("| green")
        ]
        assert rows[0] == "| red | 0 | a red light |" and len(rows) == 4
