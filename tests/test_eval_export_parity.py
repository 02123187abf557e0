"""`studio eval` describes the recognizer `studio export` writes, to the bit (issue 33, point 3).

Export prunes light VQA questions and folds ITR prompts into one direction; eval used to report D_eval p of the
run's full weights by tuning's arithmetic, so the p it printed for an image differed from the robot's (VQA opt by
4e-3 on ten such frames, ITR by 3e-9). Now eval decides each image with the exported file's own weights, calibration
and band by the runtime's arithmetic (studio.tuning.export.exported_verdicts), compared here with np.array_equal.

VQA reading answers is bit for bit end to end: answers are words, so the model's float noise never reaches p. ITR
embeddings and P(yes) are float32 forwards whose last bits depend on which copies share the batch (the runtime's
own p for one image alone and in a batch of four differ by ~1e-7 on tiny:itr), so there eval's p equals the
exported recognizer's on the model outputs the cache holds, bit for bit, and its p from the images to 1e-5.
tiny models: the figures mean nothing, only their equality does.
"""

from __future__ import annotations

import contextlib
import io
import json

import numpy as np
import pytest

from tests.test_recognizer import _frame

SETTINGS = ("opt", "one", "all")


@pytest.fixture(scope="module")
def door(tmp_path_factory):
    """spec → the folder of a 10-frame door project (6 D_opt, 4 D_eval) scored once into a shared cache."""
    from studio.cli import main
    from studio.imageio import encode_png

    made: dict[str, str] = {}

    def get(spec: str) -> str:
        if spec not in made:
            tmp = tmp_path_factory.mktemp(spec.replace(":", "-"))
            src = tmp / "src"
            for state, positive in (("open", True), ("closed", False)):
                (src / state).mkdir(parents=True)
                for i in range(5):
                    (src / state / f"{i}.png").write_bytes(encode_png(_frame(i, positive)))
            root = str(tmp / "door")
            new = ["new", root, "--states", "open,closed", "--images", str(src), "--template", "room"]
            assert main([*new, "--opt-per-state", "3", "--model", spec]) == 0
            made[spec] = root
        return made[spec]

    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("STUDIO_CACHE", str(tmp_path_factory.mktemp("cache")))
        yield get


def _eval(root: str, vqa_score: str) -> dict:
    from studio.cli import main

    tune = ["tune", root, "--generations", "10", "--population", "20", "--seed", "3", "--no-progress"]
    with contextlib.redirect_stdout(io.StringIO()):
        assert main([*tune, "--vqa-score", vqa_score]) == 0
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["eval", root, "--json", "--no-progress"]) == 0
    return json.loads(buf.getvalue())


def _export(root: str, tmp_path, setting: str):
    from studio.cli import main
    from studio.runtime import Recognizer

    out = tmp_path / f"{setting}.json"
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(["export", root, "-o", str(out), "--setting", setting]) == 0
    with pytest.warns(UserWarning, match="random weights"):
        return json.loads(out.read_text()), Recognizer.load(out)


def _eval_ids(root: str, spec: str) -> list:
    from pathlib import Path

    from studio.tuning.runs import latest_run

    return [Path(root) / "images" / f for f in latest_run(root, spec).eval_ids]


@pytest.mark.slow  # tiny:vqa scores the 10 frames and predicts them again: 1–4 min at load 10–20 (2026-12-21)
def test_eval_p_of_each_image_is_the_exported_vqa_recognizers_p_bit_for_bit(door, tmp_path):
    root = door("tiny:vqa")
    ev = _eval(root, "answers")
    images = _eval_ids(root, "tiny:vqa")
    for setting in SETTINGS:
        doc, r = _export(root, tmp_path, setting)
        if setting == "opt":  # what made the two differ most: questions pruned after the calibration was fit
            assert any(q["weight"] > 0 for q in doc["pruning"]["pruned"]), "weighted questions pruned"
        block = ev["calibration"][setting]
        assert doc["calibration"] == block["calibration"] and doc["abstain"] == block["abstain"], setting
        eval_p = np.array(block["eval"]["p"], dtype=np.float64)
        preds = r.predict_batch(images)
        assert np.array_equal(eval_p, np.array([p.p for p in preds])), setting
        if setting == "opt":  # one image at a time, as a robot asks
            assert np.array_equal(eval_p, np.array([r.predict(im).p for im in images]))
        # the figures beside p describe the same verdicts
        assert block["eval"]["coverage"] == float(np.mean([not p.unsure for p in preds])), setting


@pytest.mark.parametrize(
    ("spec", "vqa_score"),
    [("tiny:itr", "answers"), pytest.param("tiny:vqa", "p_yes", marks=pytest.mark.slow)],  # slow: as above
)
def test_eval_p_is_the_exported_recognizers_p_on_the_same_model_outputs_bit_for_bit(
    door, tmp_path, spec, vqa_score
):
    from studio.models import create_scorer
    from studio.project import load_project
    from studio.recognizer.format import itr_scores
    from studio.tuning.pipeline import collect
    from studio.tuning.runs import latest_run

    root = door(spec)
    ev = _eval(root, vqa_score)
    project, scorer = load_project(root), create_scorer(spec, device="cpu")
    run = latest_run(project, spec)
    data = collect(project, scorer, vqa_score=vqa_score)  # the model outputs the cache holds, as eval reads
    texts = [p.text for p in run.prompts]
    assert len(set(texts)) == len(texts)
    images = _eval_ids(root, spec)
    for setting in SETTINGS:
        doc, r = _export(root, tmp_path, setting)
        if spec == "tiny:itr":
            scores = itr_scores(data.embeddings_eval, r.direction)
        else:  # the kept questions' columns, read by the runtime's own VQA rule
            cols = [texts.index(q) for q in r.questions]
            scores = r.vqa_decision_scores(data.eval.raw[:, cols], data.eval.valid[:, cols])
        robot = np.array([r.decide(s).p for s in scores], dtype=np.float64)
        eval_p = np.array(ev["calibration"][setting]["eval"]["p"], dtype=np.float64)
        assert np.array_equal(eval_p, robot), setting
        if setting == "opt":  # from the images: only the float32 forward's batch dependence comes between
            from_images = np.array([p.p for p in r.predict_batch(images)], dtype=np.float64)
            np.testing.assert_allclose(eval_p, from_images, rtol=0, atol=1e-5)


def test_exported_verdicts_refuse_an_itr_file_without_embeddings(door):
    from studio.models import create_scorer
    from studio.project import load_project
    from studio.recognizer.format import RecognizerError
    from studio.tuning.export import export_from_problems, exported_verdicts, run_problems
    from studio.tuning.runs import latest_run

    root = door("tiny:itr")
    _eval(root, "answers")
    project, scorer = load_project(root), create_scorer("tiny:itr", device="cpu")
    run = latest_run(project, "tiny:itr")
    opt, ev = run_problems(project, run, scorer)
    doc, keep = export_from_problems(project, run, scorer, opt, ev)
    assert keep == list(range(len(run.prompts)))  # ITR prunes nothing
    with pytest.raises(RecognizerError, match="copy embeddings"):
        exported_verdicts(doc, keep, ev, None)
