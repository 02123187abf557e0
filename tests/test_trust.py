"""Issue 10 §1–2 end to end: tuning and the exported recognizer decide alike, with calibrated p and "unsure".

Each test would fail on the studio before schema 2: one-member pairs, one-polarity ONE candidates, stale cached
VQA parses, `eval` on other weights, the card's D_eval figure after pruning, and the calibration/abstain blocks.
"""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from studio import decision as dec
from studio import recognizer as rec
from studio.prompts import Prompt, expand
from studio.tuning import freeze, metrics
from studio.tuning.export import build_from_run, export_project
from studio.tuning.objective import Problem
from tests import fixtures_models
from tests.fixtures_models import random_images
from tests.test_recognizer import _itr_doc, _tuned_project

tiny_vqa = fixtures_models.tiny_vqa


def test_a_pair_that_lost_its_other_half_becomes_a_single():
    prompts = expand(["[open, closed] door", "[open, shut] door"])
    assert prompts == [Prompt("open door", 1, 0), Prompt("closed door", -1, 0), Prompt("shut door", -1, None)]


def test_no_itr_one_candidate_lacks_a_polarity():
    from studio.tuning.ga import one_candidates, one_weights

    # pair 0 complete; prompt 2 (+1) and prompt 3 (−1) are unpaired extras; prompt 4 a one-member pair (+1)
    b = np.array([[0.30, 0.20, 0.26, 0.20, 0.40], [0.20, 0.30, 0.24, 0.21, 0.39]])
    p = Problem.itr(b, [1, -1], [1, -1, 1, -1, 1], [0, 0, None, None, 7])
    cand = one_candidates(p)
    for row in cand:
        assert {int(s) for s in p.polarity[row > 0]} == {1, -1}, row
    # before: prompt 4 alone was a candidate that calls every image +1 and won ONE with E = 1 + 0.01·0.01 … or more
    assert one_weights(p).tolist() == [1, 1, 0, 0, 0]


def test_vqa_scores_reparse_the_cached_answer_text(tiny_vqa, tmp_path):
    from studio.imageio import encode_png
    from studio.models.answers import parse_answer
    from studio.scoring.cache import open_cache
    from studio.scoring.scores import compute_scores

    path = tmp_path / "a.png"
    path.write_bytes(encode_png(random_images(1, seed=5)[0]))
    prompts = [Prompt("Is the door open?", 1, None)]
    cache = open_cache(tmp_path / "cache")
    first = compute_scores(tiny_vqa, [("a.png", path)], prompts, cache, n_rand=2)
    # an older parser stored other verdicts beside the same texts
    for key in list(cache.iterkeys()):
        if str(key).startswith("vqa|"):
            text, parsed, p_yes = cache[key]
            cache[key] = (text, "yes" if parse_answer(text) != "yes" else "no", p_yes)
    again = compute_scores(tiny_vqa, [("a.png", path)], prompts, cache, n_rand=2)
    np.testing.assert_array_equal(again.s, first.s)
    np.testing.assert_array_equal(again.valid, first.valid)
    cache.close()


def test_eval_refuses_a_run_tuned_with_other_weights_and_names_both(tmp_path):
    from studio.tuning.pipeline import evaluate_run
    from studio.tuning.runs import RunError

    project, scorer, run, _ = _tuned_project(tmp_path, "tiny:itr")
    run.weights_sha256 = "0" * 64
    with pytest.raises(RunError) as err:
        evaluate_run(project, run, scorer, cache=tmp_path / "cache")
    assert "0" * 64 in str(err.value) and scorer.weights_sha256 in str(err.value)


def test_export_writes_schema_2_with_calibration_and_band_from_the_kfold_runs(tmp_path):
    from studio.runtime import Recognizer
    from studio.tuning.evaluate import calibrate

    project, scorer, run, problems = _tuned_project(tmp_path, "tiny:itr")
    doc = export_project(project, setting="opt", scorer=scorer, cache=tmp_path / "cache")
    assert (
        doc["schema_version"] == rec.SCHEMA_VERSION and doc["decision"]["rule"] == "itr-mean-dot-direction-v2"
    )
    assert "tracking" not in doc
    fitted = calibrate(problems["opt"], run.weights, settings=run.ga, engine="fast", seed=run.seed)
    assert doc["calibration"] == fitted["opt"].calibration.to_json()
    assert doc["abstain"] == fitted["opt"].abstain.to_json()
    # the card words the band's promise as studio.decision.describe_band does (docs/band.md's figures)
    assert dec.describe_band(fitted["opt"].abstain) in doc["model_card"]["note"]
    assert doc["abstain"]["bound"] == dec.error_upper_bound(
        round(doc["abstain"]["error"] * fitted["opt"].abstain.answered), fitted["opt"].abstain.answered
    )
    r = Recognizer.from_document(doc, scorer=scorer)
    preds = r.predict_batch([project.images_dir / f for f in run.eval_ids])
    margins = problems["eval"].margins(run.weights["opt"])[0]
    labels, p, unsure = dec.verdicts(margins, fitted["opt"].calibration, fitted["opt"].abstain)
    assert [x.p for x in preds] == pytest.approx(p.tolist(), abs=1e-4)
    assert [x.unsure for x in preds] == unsure.tolist()
    assert [x.label for x in preds] == labels.tolist()
    assert all((x.state == "unsure") == x.unsure for x in preds)


def test_all_from_templates_alone_has_no_p_and_is_never_unsure(tmp_path, tiny_vqa):
    from studio.project import create_project, load_project
    from studio.runtime import Recognizer

    create_project(tmp_path / "door", template="room", model="tiny:vqa")
    doc = export_project(load_project(tmp_path / "door"), setting="all", scorer=tiny_vqa)
    assert doc["calibration"] is None and doc["abstain"] is None
    r = Recognizer.from_document(doc, scorer=tiny_vqa)
    preds = r.predict_batch([*random_images(4, seed=3), np.zeros((20, 20, 3), np.uint8)])
    assert all(x.p is None and not x.unsure and x.label in (1, -1) for x in preds)


def test_pruned_export_card_is_measured_on_what_is_exported(tmp_path):
    project, scorer, run, problems = _tuned_project(tmp_path, "tiny:vqa")
    doc = export_project(project, setting="opt", scorer=scorer, cache=tmp_path / "cache", prune_below=0.3)
    pruned = {q["text"] for q in doc["pruning"]["pruned"]}
    assert pruned
    w = np.where([p.text in pruned for p in run.prompts], 0.0, run.weights["opt"])
    assert doc["model_card"]["accuracy"]["opt"]["d_eval"] == problems["eval"].accuracy(w)
    assert doc["model_card"]["accuracy"]["opt"]["d_opt"] == problems["opt"].accuracy(w)


def test_tracking_block_is_optional_and_range_checked():
    doc, *_ = _itr_doc()
    rec.validate(doc)
    good = copy.deepcopy(doc)
    good["tracking"] = {"ema_alpha": 1, "p_high": 0.8, "p_low": 0.2, "min_dwell_s": 0.0}
    rec.validate(good)
    rec.validate({**doc, "tracking": {}})  # every field may be left to the runtime's defaults
    for field, value, message in (
        ("ema_alpha", 0.0, r"'tracking.ema_alpha' must lie in \(0, 1\]"),
        ("p_high", 0.4, r"'tracking.p_high' must lie in \[0.5, 1\]"),
        ("p_low", 0.6, r"'tracking.p_low' must lie in \[0, 0.5\]"),
        ("min_dwell_s", -1, r"'tracking.min_dwell_s' must lie in \[0, ∞\)"),
        ("p_hi", 0.9, "'tracking.p_hi' is not known"),
        ("ema_alpha", "fast", "'tracking.ema_alpha' should be a number"),
    ):
        bad = copy.deepcopy(doc)
        bad["tracking"] = {field: value}
        with pytest.raises(rec.RecognizerError, match=message):
            rec.validate(bad)


def test_calibration_and_abstain_blocks_are_checked():
    doc, *_ = _itr_doc()
    for block, value, message in (
        (
            "calibration",
            {"method": "platt", "slope": 1.0, "n": 20},
            "'calibration.method' must be 'temperature'",
        ),
        ("calibration", {"method": "temperature", "slope": -1.0, "n": 20}, "'calibration.slope' must be ≥ 0"),
        (
            "abstain",
            {**dec.TIES_ONLY.to_json(), "half_width": 0.7},
            r"'abstain.half_width' must lie in \[0, 0.5\]",
        ),
        (
            "abstain",
            {k: v for k, v in dec.TIES_ONLY.to_json().items() if k != "met"},
            "'abstain.met' is missing",
        ),
    ):
        bad = {**copy.deepcopy(doc), block: value}
        with pytest.raises(rec.RecognizerError, match=message):
            rec.validate(bad)
    no_blocks = {k: v for k, v in doc.items() if k != "abstain"}
    with pytest.raises(rec.RecognizerError, match="'abstain' is missing"):
        rec.validate(no_blocks)


def test_eval_cli_prints_calibration_on_d_eval(tmp_path, capsys):
    from studio.cli import main

    project, *_ = _tuned_project(tmp_path, "tiny:itr")
    assert main(["eval", str(project.root), "--folds", "2"]) == 0
    out = capsys.readouterr().out
    for row in (
        "Brier, bare verdict",
        "Brier, calibrated p",
        "ECE, calibrated p",
        "coverage %",
        "accuracy answered %",
    ):
        assert row in out
    assert "unsure band" in out
    assert main(["eval", str(project.root), "--folds", "2", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert set(data["calibration"]) == {"opt", "one", "all"}
    assert 0 <= data["calibration"]["opt"]["eval"]["brier_after"] <= 1
    assert data["paper_accuracy"]["opt"]["opt"] is not None


def test_calibration_charts_mark_the_band_and_the_chosen_coverage():
    from studio.app.calibration_view import reliability_series, risk_series

    p = np.array([0.95, 0.8, 0.55, 0.45, 0.3, 0.1])
    y = np.array([1, 1, -1, 1, -1, -1])
    x, ideal, observed, band = reliability_series(p, y, 0.1)
    assert np.all(np.diff(x) > 0) and np.array_equal(ideal, x)
    assert band[(x >= 0.4) & (x <= 0.6)].min() == 1 and band[(x < 0.4 - 1e-5) | (x > 0.6 + 1e-5)].max() == 0
    mean_p, share, _ = metrics.reliability(p, y)
    np.testing.assert_allclose(np.interp(mean_p, x, observed), share)
    cov, err, target, chosen = risk_series(p, y, 0.1, 0.05)
    assert np.all(np.diff(cov) > 0) and target.tolist() == [0.05] * len(cov)
    assert cov[chosen == 1].tolist() == pytest.approx([4 / 6])  # the band answers 4 of 6
    assert np.interp(4 / 6, cov, err) == 0.0 and np.interp(1.0, cov, err) == pytest.approx(2 / 6)


def test_k_state_charts_read_the_top_state_and_its_band():
    """K states: p is the top state's probability, +1 where that state is right; a right top state of p 0.4 is
    not an error (the binary curve would call it one), and the band is every top p up to ½ + h."""
    from studio.app.calibration_view import reliability_series, risk_series

    p = np.array([0.9, 0.7, 0.4, 0.38])
    y = np.array([1, -1, 1, 1])
    x, _, _, band = reliability_series(p, y, 0.1, top=True)
    assert band[x <= 0.6].min() == 1 and band[x > 0.6 + 1e-5].max() == 0
    cov, err, _, chosen = risk_series(p, y, 0.1, 0.05, top=True)
    assert np.interp(1.0, cov, err) == pytest.approx(1 / 4)  # only the 0.7 is wrong
    assert cov[chosen == 1].tolist() == pytest.approx([2 / 4])  # 0.9 and 0.7 are above ½ + h


def test_table_shows_the_papers_own_count_beside_our_accuracy():
    from studio.tuning.evaluate import evaluate
    from studio.tuning.ga import GASettings
    from studio.tuning.paper_table import format_table

    # image 0 (−1): the +1 question's only valid answers say +1, the other question got phrase answers.
    # Ours (schema 2): 0.9 → +1, wrong. The paper's count: a = (0.1, 0) → a_w = 0.05 ≤ 0.5, wrong as well;
    # image 2 (+1): no valid answer at all — a tie, unsure (wrong for us), a_w = 0 (wrong for the paper).
    # image 3 (+1): shares 0.75 and (invalid) → ours 0.75 right; the paper's a_w = 0.375, counted wrong.
    s = np.array([[0.9, 0.0], [0.2, 0.1], [0.0, 0.0], [0.75, 0.0], [0.1, 0.2], [0.8, 0.9]])
    valid = np.array([[1, 0], [1, 1], [0, 0], [1, 0], [1, 1], [1, 1]], bool)
    labels = [-1, -1, 1, 1, -1, 1]
    p = Problem.vqa(s, valid, labels)
    w = np.ones(2)
    ev = evaluate(
        p, None, {"opt": w, "one": w, "all": w}, settings=GASettings(population=8, generations=2), k=2,
        project="Room", model_spec="hf-blip2:Salesforce/blip2-opt-2.7b",
    )  # fmt: skip
    assert ev.accuracy["all"]["opt"] == pytest.approx(4 / 6)
    assert ev.paper_accuracy["all"]["opt"] == pytest.approx(3 / 6)
    row = next(line for line in format_table([ev]).splitlines() if line.startswith("Room"))
    assert "67/50 (90)" in row  # ours / the paper's count (the paper's figure for Room, BLIP2 ALL)


def test_a_tuned_export_without_folds_is_uncalibrated_but_ties_stay_unsure(tmp_path):
    project, scorer, run, _ = _tuned_project(tmp_path, "tiny:itr")
    doc = build_from_run(run, states=("open", "closed"), scorer=scorer, setting="opt")
    assert doc["calibration"] is None and doc["abstain"] == dec.TIES_ONLY.to_json()
    assert "no calibration" in doc["model_card"]["note"]
    text = freeze.summary(doc)
    assert "unsure when |p − 0.5| ≤ 0.000 or on a tie" in text and "nothing is promised" in text
    full = export_project(project, setting="opt", scorer=scorer, cache=tmp_path / "cache")
    assert "calibrated: p = σ(" in freeze.summary(full)


def test_results_tab_refuses_a_run_tuned_with_other_weights(tmp_path):
    from studio.app.jobs import Job
    from studio.app.model_work import evaluate_latest
    from studio.tuning.runs import RunError, latest_run, save_run

    project, scorer, *_ = _tuned_project(tmp_path, "tiny:itr")
    run = latest_run(project, "tiny:itr")
    run.weights_sha256 = "f" * 64  # tuned with other weights than the ones installed here
    save_run(project, run)
    with pytest.raises(RunError) as err:
        evaluate_latest(Job("results", "evaluating", lambda job: None), project, "tiny:itr")
    assert "f" * 64 in str(err.value) and scorer.weights_sha256 in str(err.value)
