"""`--vqa-score p_yes`: VQA tuned on P(yes) (continuous) instead of the paper's answer counts, recorded in the run
and the recognizer, and decided the same way by the runtime."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

from studio import recognizer as rec
from studio.prompts import Prompt
from studio.tuning.objective import problem_from_scores
from tests.test_recognizer import _frame, _vqa_doc


def _planted():
    prompts = [Prompt("is it open?", 1, 0), Prompt("is it closed?", -1, 0)]
    return SimpleNamespace(
        prompts=prompts,
        image_ids=["a", "b"],
        s=np.array([[1.0, 0.0], [0.0, 0.0]]),
        valid=np.array([[True, True], [True, False]]),
        p_yes=np.array([[0.8, 0.3], [0.1, 0.6]]),
    )


def test_p_yes_problem_reads_p_state_plus_one_and_nothing_is_invalid():
    scores = _planted()
    answers = problem_from_scores(scores, [1, -1])
    p_yes = problem_from_scores(scores, [1, -1], vqa_score="p_yes")
    np.testing.assert_array_equal(answers.raw, scores.s)
    # P(yes) for the +1 question, 1 − P(yes) for the −1 one
    np.testing.assert_allclose(p_yes.raw, [[0.8, 0.7], [0.1, 0.4]])
    assert p_yes.valid.all() and not answers.valid.all()
    with pytest.raises(ValueError, match="answers, p_yes"):
        problem_from_scores(scores, [1, -1], vqa_score="logits")


def test_recognizer_records_the_vqa_score_and_refuses_a_mismatch():
    doc = _vqa_doc()
    assert doc["decision"] == {"rule": rec.RULES["vqa"], "threshold": 0.5}  # absent: answer counting
    old = json.loads(json.dumps(doc))
    old["decision"]["vqa_score"] = "answers"
    rec.validate(old)
    p = json.loads(json.dumps(doc))
    p["decision"].update(vqa_score="p_yes")
    rec.validate(p)
    p["decision"]["rule"] = "vqa-weighted-yes-share"  # schema 1's rule: P(yes) came with schema 2
    with pytest.raises(rec.RecognizerError, match="'decision.rule' must be 'vqa-valid-yes-share-v2'"):
        rec.validate(p)
    p["decision"]["vqa_score"] = "logits"
    with pytest.raises(rec.RecognizerError, match="'decision.vqa_score' must be 'answers' or 'p_yes'"):
        rec.validate(p)


def test_a_run_without_vqa_score_reads_as_answers(tmp_path):
    from studio.tuning.runs import RunError, TuningRun
    from tests.test_runs import make_run  # a valid run

    data = make_run().to_json()
    assert data["vqa_score"] == "answers"
    del data["vqa_score"]
    assert TuningRun.from_json(data).vqa_score == "answers"
    data["vqa_score"] = "maybe"
    with pytest.raises(RunError, match="'vqa_score' must be 'answers' or 'p_yes'"):
        TuningRun.from_json(data)


def _project(tmp_path):
    from studio.imageio import encode_png
    from studio.project import create_project

    src = tmp_path / "src"
    for state, positive in (("open", True), ("closed", False)):
        (src / state).mkdir(parents=True)
        for i in range(3):
            (src / state / f"{i}.png").write_bytes(encode_png(_frame(i, positive)))
    return create_project(
        tmp_path / "door", template="room", images_from=src, opt_per_state=2, model="tiny:vqa"
    )


def test_p_yes_round_trips_through_tune_export_and_predict(tmp_path, capsys):
    from studio.cli import main
    from studio.models import create_scorer
    from studio.project import load_project
    from studio.runtime import Recognizer
    from studio.tuning.pipeline import collect
    from studio.tuning.runs import latest_run

    root = _project(tmp_path).root
    ga = ["--generations", "5", "--population", "20", "--no-progress", "--cache", str(tmp_path / "cache")]
    assert main(["tune", str(root), "--vqa-score", "p_yes", *ga]) == 0
    assert "on P(yes)" in capsys.readouterr().out
    project = load_project(root)
    run = latest_run(project, "tiny:vqa")
    assert run.vqa_score == "p_yes"
    assert json.loads(run.path.read_text())["vqa_score"] == "p_yes"
    scorer = create_scorer("tiny:vqa", device="cpu")
    data = collect(project, scorer, cache=tmp_path / "cache", vqa_score="p_yes")
    assert data.opt.valid.all()  # P(yes) has no invalid answers

    assert main(["eval", str(root), "--folds", "2", "--no-progress", "--cache", str(tmp_path / "cache")]) == 0
    capsys.readouterr()

    out = tmp_path / "door.json"
    assert main(["export", str(root), "-o", str(out), "--setting", "opt", "--prune-below", "0"]) == 0
    doc = rec.load_document(out)
    assert doc["decision"]["rule"] == rec.RULES["vqa"] and doc["decision"]["vqa_score"] == "p_yes"
    r = Recognizer.load(out, scorer=scorer)
    assert r.vqa_score == "p_yes"
    files = [project.images_dir / f for f in run.eval_ids]
    got = np.array([p.score for p in r.predict_batch(files)])
    expected = data.eval.decision_scores(run.weights["opt"])[0]
    np.testing.assert_allclose(got, expected, atol=1e-6)
    # the answer counts give other scores: a runtime ignoring vqa_score would not pass the line above
    counted = collect(project, scorer, cache=tmp_path / "cache").eval.decision_scores(run.weights["opt"])[0]
    assert not np.allclose(counted, expected, atol=1e-3)

    # a RecognizerSet decides the same, and shares the vision pass with an answers-scored twin
    from studio.runtime import RecognizerSet

    twin = json.loads(json.dumps(doc))
    twin["decision"].update(vqa_score="answers")
    both = RecognizerSet(
        {"p": r, "a": Recognizer.from_document(twin, scorer=scorer, name="a")}
    ).predict_batch(files)
    np.testing.assert_allclose([row["p"].score for row in both], expected, atol=1e-6)
    np.testing.assert_allclose([row["a"].score for row in both], counted, atol=1e-6)
