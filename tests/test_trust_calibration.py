"""Issue 22 §3 and §5: ONE/ALL calibrated with an offset where it helps, `studio eval` showing the calibration
export writes whatever --folds says, and the recognizer file refusing what its runtime would ignore."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from studio import decision as dec
from studio import recognizer as rec
from studio.tuning import metrics
from studio.tuning.evaluate import DEFAULT_FOLDS, calibrate, calibrate_setting, evaluate
from studio.tuning.ga import GASettings
from studio.tuning.objective import Problem
from tests.test_decision import _biased_margins
from tests.test_recognizer import _itr_doc

GA = GASettings(population=8, generations=3)


def _biased_problem() -> tuple[Problem, np.ndarray]:
    """An ITR problem whose equal-weight margins are m (all above 0, separable at 0.175): b+ − b− = 2m."""
    m, y = _biased_margins()
    b = np.column_stack([0.5 + m, 0.5 - m, 0.5 + m, 0.5 - m])
    return Problem.itr(b, y, [1, -1, 1, -1], [0, 0, 1, 1]), m


def test_all_and_one_are_calibrated_with_an_offset_and_answer_both_states():
    opt, m = _biased_problem()
    assert np.allclose(opt.margins(np.ones(4))[0], m)
    weights = {s: np.ones(4) for s in ("opt", "one", "all")}
    fitted = calibrate(opt, weights, settings=GA, seed=0, eval_=opt)
    assert fitted["opt"].calibration.method == "temperature"  # OPT's threshold is the GA's: no offset
    for s in ("one", "all"):
        sc = fitted[s]
        assert sc.calibration.method == "slope-offset", s
        labels, _, unsure = dec.verdicts(opt.margins(weights[s])[0], sc.calibration, sc.abstain)
        assert set(labels[~unsure].tolist()) == {1, -1}, s
        assert sc.eval_metrics["coverage"] >= 0.9 and sc.eval_metrics["accuracy_answered"] == 1.0
    # temperature alone on the same margins answers a twentieth and never the negative state
    temp = calibrate_setting(opt, opt, np.ones(4), opt.margins(np.ones(4))[0], with_offset=False)
    assert temp.eval_metrics["coverage"] <= 0.1
    assert -1 not in dec.verdicts(opt.margins(np.ones(4))[0], temp.calibration, temp.abstain)[0].tolist()


def test_eval_with_other_folds_shows_the_calibration_export_writes():
    opt, _ = _biased_problem()
    rng = np.random.default_rng(1)
    weights = {"opt": rng.uniform(0, 1, 4), "one": np.array([1.0, 1, 0, 0]), "all": np.ones(4)}
    exported = calibrate(opt, weights, settings=GA, seed=0)  # what export writes: DEFAULT_FOLDS
    for k in (3, DEFAULT_FOLDS):
        ev = evaluate(opt, None, weights, settings=GA, seed=0, k=k)
        assert ev.k == k
        for s in ("opt", "one", "all"):
            assert ev.calibration[s]["calibration"] == exported[s].calibration.to_json(), (k, s)
            assert ev.calibration[s]["abstain"] == exported[s].abstain.to_json(), (k, s)
    from studio.tuning.evaluate import format_evaluation

    assert f"export's {DEFAULT_FOLDS}-fold runs" in format_evaluation(ev)


def test_a_band_without_a_calibration_is_refused_and_ties_only_is_not():
    doc, *_ = _itr_doc()
    rec.validate({**doc, "calibration": None, "abstain": dec.TIES_ONLY.to_json()})
    band = dec.Abstain(0.15, met=False, error=0.0, coverage=0.7, n=20, bound=0.2, confidence=0.9).to_json()
    with pytest.raises(rec.RecognizerError, match="'abstain.half_width' is 0.15 but 'calibration' is null"):
        rec.validate({**copy.deepcopy(doc), "calibration": None, "abstain": band})


def test_offset_calibration_blocks_are_checked():
    doc, *_ = _itr_doc()
    good = dec.Calibration(3.0, n=20, method=dec.OFFSET_METHOD, offset=-0.5).to_json()
    rec.validate({**copy.deepcopy(doc), "calibration": good})
    for value, message in (
        ({k: v for k, v in good.items() if k != "offset"}, "'calibration.offset' is missing"),
        ({**good, "slope": 0.0}, "'calibration.slope' must be above 0 with an offset"),
        ({**dec.Calibration(3.0, n=20).to_json(), "offset": 0.1}, "'calibration.offset' belongs to method"),
        ({**good, "method": "platt"}, "'calibration.method' must be 'temperature' or 'slope-offset'"),
    ):
        with pytest.raises(rec.RecognizerError, match=message):
            rec.validate({**copy.deepcopy(doc), "calibration": value})


def test_the_band_records_its_bound_and_old_files_migrate_without_one():
    doc, *_ = _itr_doc()
    for key, value, message in (
        ("bound", 1.5, r"'abstain.bound' must lie in \[0, 1\]"),
        ("confidence", "high", "'abstain.confidence' should be a number"),
    ):
        bad = copy.deepcopy(doc)
        bad["abstain"] = {**dec.TIES_ONLY.to_json(), key: value}
        with pytest.raises(rec.RecognizerError, match=message):
            rec.validate(bad)
    missing = copy.deepcopy(doc)
    missing["abstain"] = {k: v for k, v in dec.TIES_ONLY.to_json().items() if k != "bound"}
    with pytest.raises(rec.RecognizerError, match="'abstain.bound' is missing"):
        rec.validate(missing)
    old = copy.deepcopy(doc)
    old["schema_version"] = 3
    old["abstain"] = {k: v for k, v in dec.TIES_ONLY.to_json().items() if k not in ("bound", "confidence")}
    new = rec.migrate(old)
    assert new["schema_version"] == rec.SCHEMA_VERSION
    assert new["abstain"]["bound"] is None and new["abstain"]["confidence"] is None
    assert new["abstain"]["met"] == old["abstain"]["met"]
    rec.validate(new)


def test_the_cards_accuracy_follows_the_offset_as_the_robot_decides():
    from studio.tuning.export import _accuracy

    opt, m = _biased_problem()
    w = np.ones(4)
    assert _accuracy(opt, w, None) == 0.5  # every margin above 0: all called +1
    assert _accuracy(opt, w, dec.Calibration(10.0, n=20)) == 0.5
    assert (
        _accuracy(opt, w, dec.Calibration(50.0, n=20, method=dec.OFFSET_METHOD, offset=-50.0 * 0.175)) == 1.0
    )


def test_eval_prints_calibration_figures_recomputed_from_the_out_of_fold_margins():
    """What `studio eval` reports per setting is checked against values computed here from its parts: each
    setting's own out-of-fold margins, its own calibration (ONE/ALL with the offset where it wins), the band for
    the target passed down, and the D_eval verdicts that follow."""
    from studio.tuning.evaluate import cross_validate, format_evaluation, stratified_folds

    rng = np.random.default_rng(7)
    y = np.where(np.arange(20) < 10, 1, -1)
    b = np.column_stack([0.5 + 0.1 * y + rng.normal(0, 0.08, 20), 0.5 + rng.normal(0, 0.05, 20)])
    opt = Problem.itr(b, y, [1, -1], [0, 0])
    y2 = np.where(np.arange(16) < 8, 1, -1)
    b2 = np.column_stack([0.5 + 0.1 * y2 + rng.normal(0, 0.08, 16), 0.5 + rng.normal(0, 0.05, 16)])
    ev_problem = Problem.itr(b2, y2, [1, -1], [0, 0])
    weights = {"opt": np.array([0.7, 0.3]), "one": np.ones(2), "all": np.ones(2)}
    target = 0.1
    fitted = calibrate(opt, weights, settings=GA, seed=0, target_error=target, eval_=ev_problem)
    margins: dict = {}
    cross_validate(
        opt, stratified_folds(opt.labels, DEFAULT_FOLDS, 0), settings=GA, seed=0, oof_margins=margins
    )
    for s in ("opt", "one", "all"):
        cal = dec.choose_calibration(margins[s], y, offset=s != "opt")
        band = dec.choose_band(cal.p(margins[s]), y, target)
        assert fitted[s].calibration == cal and fitted[s].abstain == band, s
        assert band.target_error == target
        m = ev_problem.margins(weights[s])[0]
        labels, p, unsure = dec.verdicts(m, cal, band)
        got = fitted[s].eval_metrics
        assert got["coverage"] == np.mean(~unsure)
        assert got["brier_after"] == metrics.brier(p, y2) and got["ece_after"] == metrics.ece(p, y2)
        answered = ~unsure
        want = float(np.mean(labels[answered] == y2[answered])) if answered.any() else None
        assert got["accuracy_answered"] == want
    assert margins["one"].tolist() != margins["opt"].tolist()  # each setting on its own margins
    ev = evaluate(opt, ev_problem, weights, settings=GA, seed=0)
    text = format_evaluation(ev)
    coverage_row = next(line for line in text.splitlines() if line.startswith("coverage %"))
    brier_row = next(line for line in text.splitlines() if line.startswith("Brier, calibrated p"))
    for s in ("opt", "one", "all"):
        assert f"{100 * ev.calibration[s]['eval']['coverage']:.1f}" in coverage_row
        assert f"{ev.calibration[s]['eval']['brier_after']:.3f}" in brier_row
        assert dec.describe_band(dec.Abstain.from_json(ev.calibration[s]["abstain"])) in text
