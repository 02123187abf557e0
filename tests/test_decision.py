"""The one decision rule (studio.decision): VQA invalid answers and ties, calibration on planted margins whose
true posterior is known, and the abstention band's error on fresh draws."""

from __future__ import annotations

import numpy as np
import pytest

from studio import decision as dec
from tests import band_rules


def test_schema2_vqa_invalid_question_has_no_vote_and_schema1_counts_it_negative():
    shares = np.array([[1.0, 1.0, 0.0]])
    valid = np.array([[True, True, False]])  # the third question got only phrase answers
    w = [1.0, 1.0, 1.0]
    assert dec.vqa_scores(shares, valid, w, dec.RULES_V1["vqa"])[0] == pytest.approx(2 / 3)
    assert dec.vqa_scores(shares, valid, w, dec.RULES_V2["vqa"])[0] == 1.0
    # the planted case of the issue: a +1 image whose valid questions all say +1 leans to −1 under the old rule
    shares, valid = np.array([[1.0, 0.0, 0.0]]), np.array([[True, False, False]])
    assert dec.vqa_scores(shares, valid, w, dec.RULES_V1["vqa"])[0] < 0.5
    assert dec.vqa_scores(shares, valid, w, dec.RULES_V2["vqa"])[0] == 1.0


def test_schema2_all_invalid_is_a_tie_and_a_tie_is_unsure_with_a_band():
    s = dec.vqa_scores(np.zeros((1, 2)), np.zeros((1, 2), bool), [1.0, 1.0], dec.RULES_V2["vqa"])
    assert s[0] == 0.5
    tie = (0.4 + 0.6) / 2 - 0.5  # exactly 0: shares are multiples of 1/N_rand
    labels, p, unsure = dec.verdicts([tie, 0.2, -0.2], dec.Calibration(10.0), dec.TIES_ONLY)
    assert labels.tolist() == [0, 1, -1] and unsure.tolist() == [True, False, False]
    assert p[0] == 0.5
    # no band (ALL from the templates alone, schema-1 files): never unsure, a tie goes to −1 as bool(a_w > 0.5)
    labels, p, unsure = dec.verdicts([tie, 0.2], None, None)
    assert labels.tolist() == [-1, 1] and p is None and not unsure.any()


def test_weights_population_gives_one_row_per_individual():
    shares = np.array([[1.0, 0.0], [0.0, 1.0]])
    valid = np.ones((2, 2), bool)
    out = dec.vqa_scores(shares, valid, np.array([[1.0, 0.0], [0.0, 1.0]]), dec.RULES_V2["vqa"])
    assert out.tolist() == [[1.0, 0.0], [0.0, 1.0]]


def test_unknown_rule_is_refused_by_name():
    with pytest.raises(dec.DecisionError, match="unknown decision rule 'majority'"):
        dec.rule_kind("majority")


def _two_gaussians(rng, n: int, mu: float) -> tuple[np.ndarray, np.ndarray]:
    y = np.where(np.arange(n) < n // 2, 1, -1)
    return rng.normal(mu * y, 1.0), y


@pytest.mark.parametrize("mu", [0.5, 1.0])
def test_calibration_on_20_planted_margins_matches_the_true_posterior_on_average(mu):
    """m | y ~ N(y·μ, 1), equal priors: P(+1 | m) = σ(2μ m). 300 fits of 20 images each."""
    grid = np.linspace(-2.0, 2.0, 21)
    true = 1.0 / (1.0 + np.exp(-2.0 * mu * grid))
    fitted = []
    for seed in range(300):
        m, y = _two_gaussians(np.random.default_rng(seed), 20, mu)
        fitted.append(dec.fit_calibration(m, y).p(grid))
    fitted = np.array(fitted)
    assert np.max(np.abs(fitted.mean(axis=0) - true)) < 0.05
    assert np.mean(np.abs(fitted - true)) < 0.09  # and each fit is not far off either


def test_calibration_stays_finite_when_20_margins_separate_the_labels():
    m = np.r_[np.linspace(0.1, 1.0, 10), -np.linspace(0.1, 1.0, 10)]
    y = np.r_[np.ones(10), -np.ones(10)]
    cal = dec.fit_calibration(m, y)
    assert 0 < cal.slope < 100 and cal.p([0.1])[0] < 0.999
    # margins that point the wrong way carry no information: p = 0.5, everything unsure with any band
    assert dec.fit_calibration(m, -y).slope == 0.0


def test_band_error_on_fresh_draws_is_near_its_target():
    """300 fits of 20 planted images; each band applied to 2000 fresh draws (tests/band_rules.py prints more)."""
    mu, target = 1.0, 0.05
    bands = [dec.choose_band(dec.fit_calibration(m, y).p(m), y, target) for m, y in _fits(300, mu)]
    assert all(b.error <= target for b in bands if b.met)
    assert np.mean([b.met for b in bands]) > 0.8  # no band would err 16 %: most fits can meet 5 %
    measured = band_rules.fresh_draws(
        {"now": band_rules.library, "before": band_rules.count_only}, seeds=300, mu=mu, target=target
    )
    (err, se, coverage), (err_before, _, _) = measured["now"], measured["before"]
    # measured 4.9 ± 0.2 % at 48 % coverage; the count alone, chosen on the same 20 images, errs 7.3 %
    assert target - 0.01 < err <= target + 0.005 and se < 0.005
    assert 0.4 < coverage < 0.6
    assert err_before > target + 0.01  # the rule before this tolerance fails it


def _fits(seeds: int, mu: float) -> list[tuple[np.ndarray, np.ndarray]]:
    return [_two_gaussians(np.random.default_rng(seed), 20, mu) for seed in range(seeds)]


def test_band_also_needs_the_calibrated_p_to_expect_the_target():
    """Every answered verdict right, but p = 0.85 expects 15 % of them wrong: the count alone would answer all."""
    p = np.array([0.85, 0.85, 0.15, 0.15, 0.99, 0.01])
    y = np.array([1, 1, -1, -1, 1, -1])
    band = dec.choose_band(p, y, 0.05)
    assert band.met and band.half_width == pytest.approx(0.35) and band.coverage == pytest.approx(2 / 6)
    assert band.error == 0.0
    assert band_rules.count_only(p, y, 0.05) == 0.0
    # nothing meets 5 % by p's expectation: the closest band is returned, met = False, error still the count
    low = dec.choose_band(np.array([0.8, 0.2, 0.9]), np.array([1, -1, 1]), 0.05)
    assert not low.met and low.half_width == pytest.approx(0.3) and low.error == 0.0
    assert low.coverage == pytest.approx(1 / 3)


def test_band_that_cannot_meet_its_target_says_so_and_is_the_closest():
    p = np.array([0.9, 0.8, 0.7, 0.3, 0.2])
    y = np.array([-1, 1, 1, -1, 1])  # the most confident verdict is wrong
    band = dec.choose_band(p, y, 0.05)
    # every band errs: answering all errs 2/5, wider bands keep the wrong 0.9 and err more
    assert not band.met and band.error == pytest.approx(2 / 5)
    assert band.half_width == 0.0 and band.coverage == 1.0
    everything_half = dec.choose_band(np.full(4, 0.5), np.array([1, 1, -1, -1]))
    assert not everything_half.met and everything_half.coverage == 0.0


def test_band_is_the_narrowest_that_meets_the_target():
    p = np.array([0.95, 0.9, 0.6, 0.45, 0.1, 0.05])
    y = np.array([1, 1, -1, -1, -1, -1])
    band = dec.choose_band(p, y, 0.1)  # the 0.6 is wrong; the four beyond it err 0 counted, 7.5 % expected
    assert band.met and band.half_width == pytest.approx(0.1) and band.coverage == pytest.approx(4 / 6)


def test_brier_ece_and_curves():
    p, y = np.array([1.0, 0.0, 0.5, 0.5]), np.array([1, -1, 1, -1])
    assert dec.brier(p, y) == pytest.approx(0.125)
    assert dec.ece(p, y) == pytest.approx(0.0)
    assert dec.ece(np.array([0.9, 0.9]), np.array([-1, -1])) == pytest.approx(0.9)
    cov, risk = dec.risk_coverage(np.array([0.9, 0.2, 0.6]), np.array([1, 1, 1]))
    assert cov.tolist() == pytest.approx([1 / 3, 2 / 3, 1.0]) and risk.tolist() == pytest.approx(
        [0, 0.5, 1 / 3]
    )
    assert dec.hard_p([1, -1, 0]).tolist() == [1.0, 0.0, 0.5]
