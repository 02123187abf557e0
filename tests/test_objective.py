"""E_VQA / E_ITR against hand-computed values and against a loop-by-loop transcription of the paper's formulas."""

from __future__ import annotations

import math

import numpy as np
import pytest

from studio.tuning.objective import Problem, ProblemError


def paper_e_itr(b, labels, polarity, w, beta=0.01):
    """The paper's E_ITR written out with loops (b^j_w = A_j Σ p_i w_i b_ij / Σ w_i)."""
    if sum(w) == 0:
        return -math.inf
    total = 0.0
    for j in range(len(labels)):
        bw = labels[j] * sum(polarity[i] * w[i] * b[j][i] for i in range(len(w))) / sum(w)
        total += (1 if bw > 0 else 0) + beta * bw
    return total


def paper_e_vqa(s, valid, labels, w, alpha=0.01):
    """The paper's E_VQA with a_ij from the label-free share s_ij (0 where every answer was invalid)."""
    if sum(w) == 0:
        return -math.inf
    total = 0.0
    for j in range(len(labels)):
        a = [(s[j][i] if labels[j] == 1 else 1 - s[j][i]) if valid[j][i] else 0.0 for i in range(len(w))]
        aw = sum(w[i] * a[i] for i in range(len(w))) / sum(w)
        total += (1 if aw > 0.5 else 0) + alpha * aw
    return total


def test_itr_hand_computed():
    # Two images (open, closed), one pair ("open door" +1, "closed door" −1).
    b = [[0.30, 0.20], [0.22, 0.28]]
    p = Problem.itr(b, [1, -1], [1, -1], [0, 0])
    # w = (1, 1): b_w = (0.30 − 0.20)/2 = 0.05 and −(0.22 − 0.28)/2 = 0.03 → both right.
    assert p.fitness(np.array([[1.0, 1.0]]))[0] == pytest.approx(2 + 0.01 * (0.05 + 0.03))
    # w = (1, 0): b_w = 0.30 and −0.22 → one right.
    assert p.fitness(np.array([[1.0, 0.0]]))[0] == pytest.approx(1 + 0.01 * (0.30 - 0.22))
    np.testing.assert_allclose(p.weighted_scores([1.0, 1.0]), [[0.05, 0.03]])


def test_vqa_hand_computed_with_invalid_answers():
    # Image 0 is +1, image 1 is −1. Question 1 answered only invalidly on image 1.
    s = [[0.8, 0.6], [0.4, 0.0]]
    valid = [[True, True], [True, False]]
    p = Problem.vqa(s, valid, [1, -1])
    # a = [[0.8, 0.6], [0.6, 0]]; w = (1, 1): a_w = 0.7 and 0.3 → one right.
    assert p.fitness(np.ones((1, 2)))[0] == pytest.approx(1 + 0.01 * (0.7 + 0.3))
    # w = (1, 0): a_w = 0.8 and 0.6 → both right.
    assert p.fitness(np.array([[1.0, 0.0]]))[0] == pytest.approx(2 + 0.01 * 1.4)
    np.testing.assert_allclose(p.objective_matrix, [[0.8, 0.6], [0.6, 0.0]])


def test_population_matches_the_paper_formulas_row_by_row():
    rng = np.random.default_rng(3)
    n_v, n_q = 12, 9
    labels = np.where(rng.random(n_v) < 0.5, 1, -1)
    polarity = np.where(rng.random(n_q) < 0.5, 1, -1)
    b = rng.normal(0.2, 0.05, (n_v, n_q))
    s = rng.random((n_v, n_q))
    valid = rng.random((n_v, n_q)) > 0.2
    w = rng.random((40, n_q))
    w[::7] *= rng.random((6, n_q)) < 0.3  # some sparse rows
    w[5] = 0.0
    itr = Problem.itr(b, labels, polarity)
    vqa = Problem.vqa(s, valid, labels)
    for problem, reference in (
        (itr, lambda row: paper_e_itr(b.tolist(), labels, polarity, row)),
        (vqa, lambda row: paper_e_vqa(s.tolist(), valid.tolist(), labels, row)),
    ):
        expected = np.array([reference(row.tolist()) for row in w])
        got = problem.fitness(w)
        assert got[5] == -np.inf and expected[5] == -np.inf
        finite = np.isfinite(expected)
        np.testing.assert_allclose(got[finite], expected[finite], rtol=0, atol=1e-12)
        one = np.array([problem.fitness_one(row) for row in w])
        np.testing.assert_allclose(one[finite], expected[finite], rtol=0, atol=1e-12)
        # float32 populations are evaluated in float32 and agree to float32 precision.
        np.testing.assert_allclose(problem.fitness(w.astype(np.float32))[finite], expected[finite], atol=1e-4)


def test_all_zero_weights_are_minus_infinity():
    p = Problem.itr([[0.3, 0.2]], [1], [1, -1])
    assert p.fitness(np.zeros((3, 2))).tolist() == [-np.inf] * 3
    assert p.fitness_one([0.0, 0.0]) == -np.inf
    assert p.predict(np.zeros(2)).tolist() == [[0]]  # predicts nothing, which is never right
    assert p.accuracy(np.zeros(2)) == 0.0


def test_itr_prediction_uses_the_recognizer_rule():
    b = [[0.30, 0.20], [0.22, 0.28], [0.25, 0.25]]
    p = Problem.itr(b, [1, -1, 1], [1, -1])
    np.testing.assert_allclose(p.decision_scores(np.ones(2)), [[0.05, -0.03, 0.0]])
    assert p.predict(np.ones(2)).tolist() == [[1, -1, 0]]  # a score of exactly 0 is a tie: unsure (schema 2)
    assert p.accuracy(np.ones(2)) == pytest.approx(2 / 3)  # and an unsure verdict is never right
    assert p.paper_predict(np.ones(2)).tolist() == [
        [True, True, False]
    ]  # the paper's count: b_w > 0, label-aware


def test_vqa_prediction_gives_an_all_invalid_question_no_vote():
    # One −1 image; question 0 says +1 with share 0.9 but question 1 was all invalid.
    s = [[0.9, 0.0], [0.3, 0.2], [0.0, 0.0], [0.4, 0.6]]
    valid = [[True, False], [True, True], [False, False], [True, True]]
    p = Problem.vqa(s, valid, [-1, -1, 1, 1])
    # Schema 2: y = 0.9 / 1 (the invalid question is left out) → +1; 0.25 → −1; no valid answer → tie; 0.5 → tie.
    np.testing.assert_allclose(p.decision_scores(np.ones(2)), [[0.9, 0.25, 0.5, 0.5]])
    assert p.predict(np.ones(2)).tolist() == [[1, -1, 0, 0]]
    assert p.accuracy(np.ones(2)) == 0.25
    # The objective keeps the paper's a_ij = 0: image 0 has a = (0.1, 0) → a_w = 0.05, counted right by E.
    assert p.fitness(np.ones((1, 2)))[0] == pytest.approx(1 + 0.01 * (0.05 + 0.75 + 0.0 + 0.5))
    assert p.paper_predict(np.ones(2)).tolist() == [[False, True, False, False]]
    assert p.paper_accuracy(np.ones(2)) == 0.25


def test_subset_keeps_prompts_and_selects_images():
    rng = np.random.default_rng(0)
    p = Problem.vqa(rng.random((6, 4)), rng.random((6, 4)) > 0.1, [1, -1] * 3, image_ids=list("abcdef"))
    sub = p.subset([4, 1])
    assert sub.image_ids == ("e", "b")
    np.testing.assert_array_equal(sub.objective_matrix, p.objective_matrix[[4, 1]])
    w = rng.random((5, 4))
    np.testing.assert_allclose(sub.accuracy(w), (p.predict(w)[:, [4, 1]] == p.labels[[4, 1]]).mean(axis=1))
    with pytest.raises(ProblemError, match="subset rows"):
        p.subset([6])


@pytest.mark.parametrize(
    "build, message",
    [
        (lambda: Problem.itr([[0.1, 0.2]], [0], [1, -1]), "labels must be \\+1 or -1"),
        (lambda: Problem.itr([[0.1, 0.2]], [1], [1]), "polarity must have shape"),
        (lambda: Problem.itr([[0.1, np.nan]], [1], [1, -1]), "NaN"),
        (lambda: Problem.itr([0.1, 0.2], [1], [1, -1]), "2-D"),
        (lambda: Problem.itr([[0.1, 0.2]], [1], [1, -1], pairs=[0, "x"]), "pair id of prompt 1"),
        (lambda: Problem.vqa([[1.2]], [[True]], [1]), "in \\[0, 1\\]"),
        (lambda: Problem.vqa([[0.2]], [[True, False]], [1]), "valid mask must have the shape"),
    ],
)
def test_bad_input_is_refused_with_a_specific_message(build, message):
    with pytest.raises(ProblemError, match=message):
        build()


def test_wrong_weight_shape_is_refused():
    p = Problem.itr([[0.3, 0.2]], [1], [1, -1])
    with pytest.raises(ProblemError, match="weights must have shape"):
        p.fitness(np.ones((2, 3)))


def test_problems_from_the_real_score_types_agree_with_their_own_a_ij():
    from studio.prompts import Prompt
    from studio.scoring.scores import ITRScores, VQAScores
    from studio.tuning.objective import problem_from_scores

    rng = np.random.default_rng(5)
    prompts = [Prompt("open door", 1, 0), Prompt("closed door", -1, 0), Prompt("a door ajar", 1, None)]
    ids = [f"img{i}.jpg" for i in range(6)]
    labels = np.array([1, -1, 1, -1, 1, -1])
    itr = ITRScores(prompts, ids, rng.normal(0.2, 0.05, (6, 3)), rng.normal(size=(6, 5, 4)))
    p = problem_from_scores(itr, labels[[1, 3, 4]], rows=[1, 3, 4])
    assert p.kind == "itr" and p.image_ids == ("img1.jpg", "img3.jpg", "img4.jpg")
    assert p.pairs.tolist() == [0, 0, -1] and p.polarity.tolist() == [1, -1, 1]
    np.testing.assert_allclose(p.raw, itr.b[[1, 3, 4]])

    s = rng.random((6, 3))
    valid = rng.random((6, 3)) > 0.3
    vqa = VQAScores(prompts, ids, np.where(valid, s, 0.0), valid, rng.random((6, 3)))
    q = problem_from_scores(vqa, labels)
    np.testing.assert_allclose(q.objective_matrix, vqa.a(labels))  # the scores module's own a_ij
    with pytest.raises(ProblemError, match="one label per selected image"):
        problem_from_scores(vqa, labels[:2])


@pytest.mark.parametrize("kind", ["itr", "vqa"])
def test_a_tie_counts_wrong_in_the_population_and_in_the_per_individual_fitness(kind):
    """An image exactly on the threshold is not counted right by either evaluation (the paper's strict >), so the
    fast engine and the DEAP reference engine rank a tie alike; a hair above it counts one more."""

    def problem(shift: float) -> Problem:
        if kind == "itr":  # margin Σ p_i w_i b_i / Σ w_i = (b0 − b1) / 2
            return Problem.itr(np.array([[0.25 + shift, 0.25], [0.1, 0.3]]), [1, -1], [1, -1], [0, 0])
        return Problem.vqa(np.array([[0.5 + shift, 0.5 + shift], [0.2, 0.1]]), np.ones((2, 2), bool), [1, -1])

    w = np.array([1.0, 1.0])
    tie, above = problem(0.0), problem(2**-20)
    for p in (tie, above):
        assert p.fitness(w[None])[0] == pytest.approx(p.fitness_one(w), abs=1e-12)
    assert math.floor(tie.fitness_one(w)) == 1  # only the clear negative image counts
    assert math.floor(above.fitness_one(w)) == 2
    assert math.floor(tie.fitness(w[None].astype(np.float32))[0]) == 1
