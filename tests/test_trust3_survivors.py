"""Tests for the survivors of the second fresh mutation sample (issue 33, third round; tests/mutation/mutants.py,
the `g-…` mutants): each is named after what it catches and fails with its mutant."""

from __future__ import annotations

import numpy as np

from studio import states as st
from studio.runtime.tracker import KStateTracker, TrackerSettings
from studio.tuning.evaluate_k import calibrate_setting_k, confusion
from studio.tuning.objective import Problem
from tests import fixtures_models
from tests.test_tracker_k import LIGHT, _k

tiny_itr = fixtures_models.tiny_itr


def test_a_k_state_vqa_question_without_a_valid_answer_counts_against_the_labelled_state():
    """g-objk-invalid. One image of state 0, one question per state; the state-0 question got no valid answer,
    the two others answer "no". Their evidence leaves state 0 ahead of each rival by 0.5, but the question
    without an answer costs 1 (D = −1), so the image is not counted right: E is the bonus alone."""
    y = np.array([[0.5, 0.0, 0.0]])
    valid = np.array([[False, True, True]])
    prob = Problem.vqa_k(y, valid, [0], [0, 1, 2], 3)
    e = prob.fitness_one(np.ones(3))
    assert e < 1.0  # with 0 instead of −1 the image would count (E = 1 + the bonus)
    assert e == prob.fitness(np.ones((1, 3)))[0]


def test_k2_vqa_state_scores_read_a_negative_questions_share_back_as_its_yes_share():
    """g-objk-yes-share. K = 2 VQA: the binary problem holds the share implying state 0 (1 − yes for a state-1
    question); state_scores must turn it back into the yes share, so S_0 is the binary VQA score."""
    y = np.array([[0.8, 0.3], [0.2, 0.9], [0.6, 0.6]])
    valid = np.ones_like(y, dtype=bool)
    prob = Problem.vqa_k(y, valid, [0, 1, 0], [0, 1], 2)
    w = np.array([0.7, 0.3])
    s = prob.state_scores(w)[0]
    np.testing.assert_allclose(s[:, 0], prob.decision_scores(w)[0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(s[:, 0], (0.7 * y[:, 0] + 0.3 * (1 - y[:, 1])) / 1.0, rtol=0, atol=1e-12)


def test_an_unsure_k_state_verdict_lands_in_the_unsure_column_of_the_confusion_matrix():
    """g-evk-unsure-column. Three states, one prompt each; image 1's two top states tie: the K × (K + 1) matrix
    counts it in the last column, not as state 0."""
    b = np.array([[0.9, 0.1, 0.2], [0.5, 0.5, 0.1], [0.1, 0.2, 0.9]])
    prob = Problem.itr_k(b, [0, 1, 2], [0, 1, 2], 3)
    m = confusion(prob, np.ones(3))
    assert m == [[1, 0, 0, 0], [0, 0, 0, 1], [0, 0, 1, 0]]


def test_k_state_accuracy_answered_leaves_the_unsure_images_out():
    """g-evk-answered. A planted weak K = 3 problem whose band leaves most of D_eval unsure: the accuracy on what
    is answered is that of the answered images only (here 0.4), not the share right over all of them."""
    from studio.bench.ga import planted_itr_k

    pl = planted_itr_k(n_opt=30, n_eval=30, strength=1.0, seed=1)
    w = np.ones(pl.opt.n_prompts)
    c = calibrate_setting_k(pl.opt, pl.eval, w, pl.opt.state_scores(w)[0], target_error=0.05)
    state, _, unsure, _ = st.k_verdicts(pl.eval.state_scores(w)[0], c.calibration, c.abstain)
    ye = np.asarray(pl.eval.labels)
    assert 0 < c.eval_metrics["coverage"] < 1
    answered = ~unsure
    want = float(np.mean(state[answered] == ye[answered]))
    assert want != float(np.mean(state == ye))  # the planted case tells the two apart
    assert c.eval_metrics["accuracy_answered"] == want


def test_a_k_state_frame_tied_between_two_states_does_not_break_a_run():
    """g-ktrk-own-tie. The light is red; green frames start a run; one frame tied between red and green (its own
    top state is no state) keeps the smoothed p past green's threshold: the run goes on, and the event is
    backdated to the first green frame. Read as "red" (the first of the tied), it would break the run, and the
    event would start after the tie."""
    tracker = KStateTracker(LIGHT, TrackerSettings(ema_alpha=0.5, p_high=0.6, p_low=0.5, min_dwell_s=0.0))
    red, green, tie = [0.9, 0.05, 0.05], [0.05, 0.05, 0.9], [0.45, 0.1, 0.45]
    stream = [red] * 6 + [green] * 2 + [tie] + [green] * 4  # the tie is frame 8
    events = []
    for i, p in enumerate(stream):
        ev = tracker.update(i / 10, _k(p), i)
        if ev is not None:
            events.append(ev)
    assert [e.state for e in events] == ["red", "green"]
    # from the first green frame, confirmed past the tie
    assert (events[1].frame, events[1].confirmed_frame) == (6, 9)


# --- the node's options -------------------------------------------------------------------------------------


def test_a_health_window_over_an_hour_is_refused_by_name():
    """g-node-health-window. The window's upper bound (3600 s) holds, and the error names the field."""
    import pytest

    from studio.runtime.node_options import NodeOptionError, NodeSettings

    assert NodeSettings(("door.json",), health_window=3600).health_window == 3600
    with pytest.raises(NodeOptionError, match=r"health_window must be in \(0, 3600\]"):
        NodeSettings(("door.json",), health_window=3600.5)


# --- the run picker -----------------------------------------------------------------------------------------


def test_the_picker_ranks_runs_by_d_eval_before_d_opt(tmp_path):
    """g-rp-eval-first. A run better on D_eval is the default over one better on D_opt (which it tuned on)."""
    from studio.app import run_picker as rp
    from tests.test_run_picker import saved

    saved(tmp_path, stopped=False, eval_acc=0.6, opt_acc=0.95)
    on_eval = saved(tmp_path, stopped=False, eval_acc=0.8, opt_acc=0.7)
    saved(tmp_path, stopped=False, eval_acc=0.55, opt_acc=1.0)  # the newest, best on D_opt
    assert rp.best(rp.run_choices(tmp_path, rp_spec())).path == on_eval.path


def test_the_picker_leaves_out_a_run_of_another_model_in_the_same_folder(tmp_path):
    """g-rp-spec. Two specs can share a runs/ folder name: a run recorded for the other spec is not offered."""
    import json

    from studio.app import run_picker as rp
    from tests.test_run_picker import saved

    mine = saved(tmp_path, stopped=False, eval_acc=0.6)
    theirs = saved(tmp_path, stopped=False, eval_acc=0.9)
    doc = json.loads(theirs.path.read_text())
    doc["model_spec"] = "openclip:ViT-B-32/openai-other"
    theirs.path.write_text(json.dumps(doc))
    assert [c.path for c in rp.run_choices(tmp_path, rp_spec())] == [mine.path]


def test_two_runs_that_read_alike_get_two_labels(tmp_path):
    """g-rp-dup-label. Two runs of the same minute, engine, generations and accuracies: the second label names
    its file, so the picker's two entries can be told apart."""
    from studio.app import run_picker as rp
    from tests.test_run_picker import saved

    a = saved(tmp_path, stopped=False, eval_acc=0.6)
    b = saved(tmp_path, stopped=False, eval_acc=0.6)
    labels = [c.label for c in rp.run_choices(tmp_path, rp_spec())]
    assert len(set(labels)) == 2
    assert rp.describe(a, "opt") == rp.describe(b, "opt")  # alike, as planted
    assert any(a.path.stem in label or b.path.stem in label for label in labels)


def rp_spec() -> str:
    from tests.test_run_picker import SPEC

    return SPEC


# --- D_opt balancing ----------------------------------------------------------------------------------------


def _labelled_project(tmp_path, n: int):
    from studio.imageio import encode_png
    from studio.project import create_project

    src = tmp_path / "src"
    for state in ("open", "closed"):
        (src / state).mkdir(parents=True)
        for i in range(n):
            img = np.full((12, 16, 3), 40 * i + (0 if state == "open" else 7), np.uint8)
            (src / state / f"{state}{i}.png").write_bytes(encode_png(img))
    return create_project(tmp_path / "p", template="room", images_from=src, opt_per_state=n)


def test_balancing_never_moves_a_pinned_image_out_of_d_opt(tmp_path):
    """g-bal-pins. Every image in D_opt, N lowered to 1: the unpinned ones go to D_eval, the pinned one stays."""
    from studio.app import balance

    project = _labelled_project(tmp_path, 3)
    opened = [e.file for e in project.images if e.label == 1 and e.split == "opt"]
    assert len(opened) == 3
    balance.pin(project, [opened[-1]])  # the newest: the first to go if the pin were ignored
    balance.rebalance(project, per_state=1)
    split = {e.file: e.split for e in project.images}
    assert split[opened[-1]] == "opt"


def test_a_per_state_count_of_zero_still_keeps_one_image_of_each_state(tmp_path):
    """g-bal-at-least-one. N = 0 in the settings would empty D_opt and leave the GA nothing: N is at least 1."""
    from studio.app import balance

    project = _labelled_project(tmp_path, 2)
    project.settings["opt_per_state"] = 0
    assert balance.opt_per_state(project) == 1


# --- the atomic project commit (studio.project.commit.apply) --------------------------------------------------


def _failing_replace(monkeypatch, fail_from: int, once: bool = False):
    """os.replace failing from its `fail_from`-th call on (an I/O error mid-commit; the journal's atomic write
    is the first call); once: only that call fails."""
    import os

    from studio.project import commit

    calls = {"n": 0}
    real = os.replace

    def replace(src, dst, *a, **k):
        calls["n"] += 1
        if calls["n"] == fail_from or (calls["n"] > fail_from and not once):
            raise OSError(5, "Input/output error (planted)")
        return real(src, dst, *a, **k)

    monkeypatch.setattr(commit.os, "replace", replace)


def test_an_undone_commit_removes_the_new_file_it_had_renamed_in(tmp_path, monkeypatch):
    """g-commit-undo-new. a.json is new, b.json existed; the rename of b.json fails: the undo puts b.json back
    and removes a.json (this commit made it), and the journal goes (the undo worked)."""
    import pytest

    from studio.project import commit

    (tmp_path / "b.json").write_text("old b")
    _failing_replace(monkeypatch, fail_from=3, once=True)  # after the journal's write and a.json's rename
    with pytest.raises(OSError, match="planted"):
        commit.apply(tmp_path, [], {"a.json": "new a", "b.json": "new b"})
    monkeypatch.undo()
    assert not list(tmp_path.glob(".a.json.*"))  # nor anything written ahead for it
    assert not (tmp_path / "a.json").exists()
    assert (tmp_path / "b.json").read_text() == "old b"
    # nor b.json's second name: renaming one link of a file onto another does nothing (rename(2)), so the undo
    # removes it instead
    assert not list(tmp_path.glob(".b.json.*"))
    assert not (tmp_path / commit.COMMIT_FILE).exists()


def test_a_commit_whose_undo_fails_keeps_its_journal_for_the_next_open(tmp_path, monkeypatch):
    """g-commit-undo-failed. The image move worked, the label file's rename failed, and moving the image back
    fails too: `.commit.json` stays, so the next open finishes the edit instead of leaving it half done."""
    import pytest

    from studio.project import commit

    (tmp_path / "images").mkdir()
    (tmp_path / "images" / "x.png").write_bytes(b"png")
    (tmp_path / "labels.json").write_text("old")
    # the journal and the move work; every rename after them fails, the undo's too
    _failing_replace(monkeypatch, fail_from=3)
    moves = [(tmp_path / "images" / "x.png", tmp_path / ".trash" / "x.png")]
    with pytest.raises(OSError, match="planted"):
        commit.apply(tmp_path, moves, {"labels.json": "new"})
    monkeypatch.undo()
    assert (tmp_path / ".trash" / "x.png").exists()  # moved, and the move back failed
    assert (tmp_path / commit.COMMIT_FILE).exists()


# --- the node core ------------------------------------------------------------------------------------------


def test_time_going_back_is_judged_against_the_newest_of_the_trackers_clocks(tiny_itr, tmp_path):
    """g-node-time-max. A discrete and a continuous recognizer; on the frame at t = 11 the continuous one's
    prediction fails after the discrete tracker took the frame, so the two clocks part (11 and 10). A frame at
    t = 10.5 went back for the discrete tracker: tracking starts afresh and the frame is published. Judged against
    the older clock it would reach the discrete tracker as time going back and be dropped."""
    from studio.runtime.node import Incoming, NodeCore
    from studio.runtime.node_options import NodeSettings
    from tests import fixtures_robot as fr
    from tests.test_node_core import Log, _continuous_copy, _door_change, _image

    cont = _continuous_copy(tmp_path)
    door = fr.build_recognizer(tiny_itr, tmp_path / "door.json")
    log = Log()
    core = NodeCore(NodeSettings(recognizers=(str(door), str(cont)), watch_files=False), "/t", log)
    frame = _door_change()[0]
    assert core.process(Incoming(_image(frame, 10.0), "sensor_msgs/msg/Image", 0.0)) is not None
    opening = core._progressing()["opening"].recognizer
    real = opening.predict

    def fails(image):
        raise RuntimeError("planted: the progress model failed")

    opening.predict = fails
    assert core.process(Incoming(_image(frame, 11.0), "sensor_msgs/msg/Image", 0.0)) is None
    opening.predict = real
    out = core.process(Incoming(_image(frame, 10.5), "sensor_msgs/msg/Image", 0.0))
    assert out is not None and out.t == 10.5
    assert any("time went back from 11.000 to 10.500" in line for line in log.lines)


def test_the_old_json_stays_readable_until_the_new_one_replaces_it(tmp_path, monkeypatch):
    """g-commit-second-name. A reader of labels.json mid-commit finds the old file or the new one, never none: at
    the moment the new text is renamed in, the old file is still there under its name (the commit gave it a
    second name to undo from, instead of renaming it aside)."""
    import os

    from studio.project import commit

    (tmp_path / "labels.json").write_text("old")
    seen: list[bool] = []
    real = os.replace

    def replace(src, dst, *a, **k):
        if os.path.basename(dst) == "labels.json":
            seen.append(os.path.exists(dst))
        return real(src, dst, *a, **k)

    monkeypatch.setattr(commit.os, "replace", replace)
    commit.apply(tmp_path, [], {"labels.json": "new"})
    monkeypatch.undo()
    assert seen == [True]
    assert (tmp_path / "labels.json").read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["labels.json"]  # the second name went afterwards
