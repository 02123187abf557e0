"""The one decision rule (studio.decision): VQA invalid answers and ties, calibration on planted margins whose
true posterior is known, and the abstention band's error on fresh draws."""

from __future__ import annotations

import math

import numpy as np
import pytest

from studio import decision as dec
from studio.tuning import metrics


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


def test_error_upper_bound_is_clopper_pearson():
    from scipy.stats import beta

    for k in (1, 5, 20, 45, 80):
        assert dec.error_upper_bound(0, k) == pytest.approx(1 - 0.1 ** (1 / k), abs=1e-9)  # closed form
    for e, k in ((1, 20), (3, 80), (5, 160), (19, 20)):
        assert dec.error_upper_bound(e, k) == pytest.approx(beta.ppf(0.9, e + 1, k - e), abs=1e-9)
    assert dec.error_upper_bound(0, 10, confidence=0.5) == pytest.approx(1 - 0.5 ** (1 / 10), abs=1e-9)
    assert dec.error_upper_bound(0, 0) == 1.0 and dec.error_upper_bound(4, 4) == 1.0
    # 45 images without an error are the fewest that promise 5 % at 90 %
    assert dec.answers_to_promise() == 45
    assert dec.error_upper_bound(0, 45) <= 0.05 < dec.error_upper_bound(0, 44)
    assert dec.answers_to_promise(0.0) is None


def test_a_promise_needs_45_answered_images_without_an_error():
    y = np.where(np.arange(46) % 2 == 0, 1, -1)
    p = np.where(y > 0, 0.99, 0.01)
    met = dec.choose_band(p[:45], y[:45])
    assert met.met and met.half_width == 0.0 and met.coverage == 1.0 and met.bound <= 0.05
    short = dec.choose_band(p[:44], y[:44])  # the same images less one: nothing can be promised
    assert not short.met and short.half_width == 0.0 and short.error == 0.0
    assert short.bound == pytest.approx(1 - 0.1 ** (1 / 44))
    assert (
        dec.labels_to_promise(short) == 1
    )  # 45 answered at full coverage: one more image, a label per state


def test_the_promise_stops_at_the_first_band_that_fails():
    """Fixed-sequence testing: 45 confident right images, then a wrong one, then 100 less confident right ones. The
    widest band (1 error in 146: bound 2.6 %) would pass alone, but the sequence stops where the error comes in."""
    conf = np.r_[np.linspace(0.49, 0.40, 45), 0.39, np.linspace(0.38, 0.30, 100)]
    y = np.ones(146, dtype=int)
    y[45] = -1  # the 46th most confident verdict (p > 0.5) is wrong
    band = dec.choose_band(0.5 + conf, y)
    assert dec.error_upper_bound(1, 146) < 0.05
    assert band.met and band.coverage == pytest.approx(45 / 146) and band.error == 0.0
    assert band.half_width == pytest.approx(0.39)


def test_the_promise_holds_on_fresh_draws_for_9_recognizers_in_10():
    """docs/band.md's claim, on other seeds: a card that says met errs above 5 % on fresh draws for at most 1
    recognizer in 10 (the 90 % bound; binomial allowance for 300 fits), and with 20 images nothing is met."""
    from studio.bench.band import measure

    row = measure("gauss", 1.0, 80, fits=300, fresh=2000, seed0=50_000)
    assert row.n_met > 0 and row.false_promise <= 0.10 + 0.05
    small = measure("gauss", 1.0, 20, fits=200, fresh=2000, seed0=60_000)
    assert small.met == 0.0 and small.within_bound >= 0.85
    # and the aimed band is a real band, not an empty one: it answers a fair share at μ = 1
    assert 0.3 < small.coverage < 0.7


def test_describe_band_words_the_promise_as_it_holds():
    y = np.where(np.arange(46) % 2 == 0, 1, -1)
    p = np.where(y > 0, 0.99, 0.01)
    met = dec.describe_band(dec.choose_band(p[:45], y[:45]))
    assert met.startswith("promise met: the answered images err at most 5.0 % (90 % upper bound, 45 of 45")
    assert "of all recognizers at most 1 in 10 gets this promise and errs above the target" in met
    aimed = dec.describe_band(dec.choose_band(p[:20], y[:20]))
    assert "promise not met: the band aims at 5 % error but can promise only 10.9 %" in aimed
    assert "about 13 more labels per state" in aimed  # 45 answered at full coverage: 25 more images
    closest = dec.describe_band(
        dec.choose_band(np.array([0.9, 0.8, 0.7, 0.3, 0.2]), np.array([-1, 1, 1, -1, 1]))
    )
    assert "comes closest to 5 %" in closest
    none = dec.describe_band(dec.choose_band(np.full(4, 0.5), np.array([1, 1, -1, -1])))
    assert none == "the band answers none of the 4 out-of-fold images: it can promise nothing"
    old = dec.Abstain(0.1, met=True, error=0.0, coverage=0.5, n=20)  # a schema-3 file: its met was no promise
    assert "no error bound recorded" in dec.describe_band(old) and "not a promise" in dec.describe_band(old)


def test_band_also_needs_the_calibrated_p_to_expect_the_target():
    """Every answered verdict right, but p = 0.85 expects 15 % of them wrong: the count alone would answer all."""
    p = np.array([0.85, 0.85, 0.15, 0.15, 0.99, 0.01])
    y = np.array([1, 1, -1, -1, 1, -1])
    band = dec.choose_band(p, y, 0.05)
    assert not band.met and band.half_width == pytest.approx(0.35) and band.coverage == pytest.approx(2 / 6)
    assert band.error == 0.0 and band.bound == pytest.approx(1 - 0.1 ** (1 / 2))
    # nothing meets 5 % by p's expectation: the closest band is returned, error still the count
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


def test_band_aims_with_the_narrowest_that_meets_the_target():
    p = np.array([0.95, 0.9, 0.6, 0.45, 0.1, 0.05])
    y = np.array([1, 1, -1, -1, -1, -1])
    band = dec.choose_band(p, y, 0.1)  # the 0.6 is wrong; the four beyond it err 0 counted, 7.5 % expected
    assert not band.met and band.half_width == pytest.approx(0.1) and band.coverage == pytest.approx(4 / 6)
    # a band at exactly an image's |p − 0.5| leaves that image unsure: 0.6 and 0.45 are inside h = 0.1
    assert dec.verdicts([0.0], None, band)[2].tolist() == [True]
    assert band.unsure(np.array([0.6, 0.4, 0.6000001, 0.45])).tolist() == [True, True, False, True]
    quarter = dec.Abstain(0.25)  # an edge float arithmetic hits exactly: |0.75 − 0.5| = 0.25
    edge = np.array([0.75, 0.25, 0.75 + 1e-12, 0.25 - 1e-12])
    assert quarter.unsure(edge).tolist() == [True, True, False, False]
    labels, _, unsure = dec.verdicts(np.array([1.0, -1.0]), dec.Calibration(math.log(3.0)), quarter)
    assert unsure.tolist() == [True, True] and labels.tolist() == [0, 0]  # p = 0.75 and 0.25: on the edge


def test_brier_ece_and_curves():
    p, y = np.array([1.0, 0.0, 0.5, 0.5]), np.array([1, -1, 1, -1])
    assert metrics.brier(p, y) == pytest.approx(0.125)
    assert metrics.ece(p, y) == pytest.approx(0.0)
    assert metrics.ece(np.array([0.9, 0.9]), np.array([-1, -1])) == pytest.approx(0.9)
    cov, risk = metrics.risk_coverage(np.array([0.9, 0.2, 0.6]), np.array([1, 1, 1]))
    assert cov.tolist() == pytest.approx([1 / 3, 2 / 3, 1.0]) and risk.tolist() == pytest.approx(
        [0, 0.5, 1 / 3]
    )
    assert metrics.hard_p([1, -1, 0]).tolist() == [1.0, 0.0, 0.5]


def _biased_margins() -> tuple[np.ndarray, np.ndarray]:
    """ITR margins a threshold at 0.175 separates perfectly, all above 0 (a prompt set biased towards +1)."""
    rng = np.random.default_rng(3)
    y = np.where(np.arange(20) < 10, 1, -1)
    return np.where(y > 0, rng.uniform(0.20, 0.30, 20), rng.uniform(0.05, 0.15, 20)), y


def test_an_offset_lets_biased_margins_answer_both_states():
    m, y = _biased_margins()
    temp = dec.choose_calibration(m, y, offset=False)
    labels, _, _ = dec.verdicts(m, temp, dec.choose_band(temp.p(m), y))
    assert temp.method == "temperature" and -1 not in labels.tolist()  # never says the negative state
    both = dec.choose_calibration(m, y, offset=True)
    assert both.method == "slope-offset" and both.offset < 0
    assert (
        10 < both.slope < 200
    )  # separated margins: Firth keeps the slope finite (plain likelihood diverges)
    # and it solves Firth's score equation X'(t − p + h(½ − p)) = 0, h the hat matrix's diagonal
    x = np.column_stack([m, np.ones(m.size)])
    p = both.p(m)
    w = p * (1 - p)
    inv = np.linalg.inv(x.T @ (w[:, None] * x))
    h = w * np.einsum("ij,jk,ik->i", x, inv, x)
    assert np.abs(x.T @ ((y > 0) - p + h * (0.5 - p))).max() < 1e-6
    assert 0.15 < -both.offset / both.slope < 0.2  # p crosses one half between the two groups
    band = dec.choose_band(both.p(m), y)
    labels, p, unsure = dec.verdicts(m, both, band)
    assert set(labels[~unsure].tolist()) == {1, -1} and band.coverage >= 0.9
    assert np.array_equal(labels[~unsure], y[~unsure])
    assert np.array_equal(labels[~unsure] > 0, p[~unsure] > 0.5)  # the verdict follows p


def test_the_offset_is_chosen_only_where_it_predicts_better():
    # centred margins (a tuned threshold): leave-one-out log loss keeps temperature in most fits
    chosen = [
        dec.choose_calibration(*_two_gaussians(np.random.default_rng(s), 20, 1.0), offset=True).method
        for s in range(40)
    ]
    assert chosen.count("temperature") >= 30
    # shifted margins: the offset wins in most
    shifted = [
        dec.choose_calibration(m + 1.5, y, offset=True).method
        for m, y in (_two_gaussians(np.random.default_rng(s), 20, 1.0) for s in range(40))
    ]
    assert shifted.count("slope-offset") >= 30
    # no information, or margins pointing the wrong way: no offset fit, temperature (p = 0.5)
    m, y = _biased_margins()
    assert dec.fit_calibration_offset(m, -y) is None
    assert dec.fit_calibration_offset(np.ones(5), np.array([1, -1, 1, -1, 1])) is None
    assert dec.choose_calibration(m, -y, offset=True).slope == 0.0


def test_offset_calibration_round_trips_and_temperature_writes_no_offset():
    cal = dec.Calibration(3.0, n=20, method=dec.OFFSET_METHOD, offset=-0.5)
    assert dec.Calibration.from_json(cal.to_json()) == cal
    assert "offset" not in dec.Calibration(3.0, n=20).to_json()
    assert cal.p([0.5 / 3.0])[0] == pytest.approx(0.5)


def test_ece_leaves_nan_p_out_and_puts_p_1_in_the_last_bin():
    p, y = np.array([0.9, np.nan, 0.9]), np.array([1, 1, 1])
    assert metrics.ece(p, y) == pytest.approx(0.1)  # NaN counted in the denominator would give 0.0667
    assert np.isnan(metrics.ece(np.array([np.nan]), np.array([1])))
    assert metrics.ece(np.array([1.0, 0.92]), np.array([-1, 1])) == pytest.approx(
        0.46
    )  # one bin: 0.96 vs 0.5
    assert metrics.ece(np.array([1.0, 0.05]), np.array([1, -1]), bins=2) == pytest.approx(0.025)
    mean_p, share, count = metrics.reliability(np.array([1.0, np.nan, 0.0]), np.array([1, 1, -1]))
    assert mean_p.tolist() == [0.0, 1.0] and count.tolist() == [1, 1]


def test_an_answer_other_than_yes_no_invalid_is_refused():
    shares, valid = dec.shares_and_valid([["yes", "no", "invalid"]], [1, 1, -1])
    assert shares.tolist() == [1.0, 0.0, 0.0] and valid.tolist() == [True, True, False]
    with pytest.raises(dec.DecisionError, match="answer 'Yes' to question 0"):
        dec.shares_and_valid([["Yes", "no"]], [1, 1])
    with pytest.raises(dec.DecisionError, match="answer 'maybe' to question 1"):
        dec.shares_and_valid([["yes", "maybe"]], [1, -1])
