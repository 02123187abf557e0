"""Active labelling on planted scores: uncertainty order reaches a target held-out accuracy with fewer labels.

The planted task is the situation active labelling exists for. Two pairs of prompts carry the state; two
"distractor" pairs agree with them on most images but say the opposite on a few hard ones (a lit fridge that looks
open, a door ajar); the rest carry only per-image noise. On easy images alone the GA cannot tell the true pairs from
the distractors, so random labelling must wait to stumble on hard images, while the smallest margin under the
current weights points straight at them.
"""

from __future__ import annotations

import numpy as np
import pytest

from studio.tuning import active
from studio.tuning.ga import GASettings
from studio.tuning.objective import Problem
from tests import fixtures_models

tiny_itr = fixtures_models.tiny_itr

GA = GASettings(population=40, generations=40)
SEEDS = range(20)
BUDGET = 30
TARGET = 0.97


def planted_ambiguous(n: int, seed: int, hard_share: float = 0.1, gamma: float = 0.05) -> Problem:
    rng = np.random.default_rng(seed)
    labels = np.where(np.arange(n) % 2 == 0, 1, -1)
    rng.shuffle(labels)
    hard = rng.random(n) < hard_share
    kinds = np.repeat([0, 1, 2], [2, 2, 6])  # true, distractor, noise pairs
    s = np.zeros((n, kinds.size))
    s[:, kinds == 0] = (labels * gamma)[:, None]
    s[:, kinds == 1] = (np.where(hard, -1, 1) * labels * 1.5 * gamma)[:, None]
    s += rng.normal(size=s.shape) * 0.03
    polarity = np.tile([1, -1], kinds.size)
    b = 0.2 + np.repeat(s, 2, axis=1) * polarity[None, :]
    pairs = np.repeat(np.arange(kinds.size), 2).tolist()
    return Problem.itr(b, labels, polarity, pairs, image_ids=[f"img{i:03d}" for i in range(n)])


POOL = planted_ambiguous(200, seed=1)
HELD_OUT = planted_ambiguous(300, seed=2)  # fixed across all seeds and both orders


def _mean_labels(strategy: str) -> tuple[float, int]:
    needed, missed = [], 0
    for seed in SEEDS:
        curve = active.simulate(POOL, HELD_OUT, strategy, budget=BUDGET, seed=seed, settings=GA)
        n = curve.labels_to(TARGET)
        missed += n is None
        needed.append(BUDGET + 1 if n is None else n)  # a miss counts as one more than the budget
    return float(np.mean(needed)), missed


def test_uncertainty_order_needs_fewer_labels_than_random():
    margin, margin_missed = _mean_labels("margin")
    random, random_missed = _mean_labels("random")
    print(
        f"\nlabels to {TARGET:.0%} held-out accuracy (cold start 2 per state, {len(SEEDS)} seeds, budget {BUDGET}, "
        f"a miss counts {BUDGET + 1}): margin {margin:.1f} (missed {margin_missed}), "
        f"random {random:.1f} (missed {random_missed})"
    )
    assert margin < random - 2, (margin, random)
    assert margin_missed <= random_missed


def test_margin_order_puts_the_least_sure_first():
    pool = Problem.itr(
        np.array([[0.5, 0.1], [0.02, 0.0], [-0.3, 0.0], [0.0, 0.01]]),
        [1, 1, 1, 1],
        [1, -1],
        [0, 0],
        image_ids=["a", "b", "c", "d"],
    )
    # decision = (b_pos − b_neg) / 2 with equal weights: a 0.2, b 0.01, c −0.15, d −0.005
    got = active.rank(pool, np.ones(2), n=3)
    assert [s.image_id for s in got] == ["d", "b", "c"]
    assert got[0].margin == pytest.approx(0.005)


def test_disagreement_puts_split_votes_first():
    b = np.array([[0.3, -0.1], [0.2, 0.3], [-0.3, 0.3]])
    pool = Problem.itr(b, [1, 1, 1], [1, 1], image_ids=["x", "y", "z"])
    folds = [np.array([1.0, 0.0]), np.array([0.0, 1.0])]  # the two folds split on x and z, agree on y
    got = active.rank(pool, folds, strategy="disagreement")
    assert got[-1].image_id == "y"  # both folds say +1 on y
    assert {got[0].image_id, got[1].image_id} == {"x", "z"}
    assert got[0].disagreement == 0.5


def test_cold_start_with_one_state_uses_all_weights_and_bad_strategy_is_named():
    one_state = POOL.subset(np.flatnonzero(POOL.labels > 0)[:3])
    np.testing.assert_array_equal(active.fit_weights(one_state), np.ones(POOL.n_prompts))
    with pytest.raises(ValueError, match="unknown strategy 'best'"):
        active.rank(POOL, np.ones(POOL.n_prompts), strategy="best")


# ---- on a project: studio.tuning.suggest.suggest and `studio suggest` --------------------------------------------------


def _project(tmp_path):
    from studio.imageio import encode_png
    from studio.project import create_project

    project = create_project(
        tmp_path / "p", positive="open", negative="closed", template="room", model="tiny:itr"
    )
    for i in range(10):
        img = np.random.default_rng(700 + i).integers(0, 256, (24, 32, 3), dtype=np.uint8)
        label = None if i >= 4 else (1 if i % 2 == 0 else -1)
        project.add_image(encode_png(img), f"im{i}.png", label, "opt")
    project.save()
    return project


def test_suggest_ranks_only_unlabelled_images_by_margin(tmp_path, tiny_itr):
    from studio.tuning.suggest import suggest

    project = _project(tmp_path)
    result = suggest(project, tiny_itr, 3, cache=tmp_path / "cache")
    assert result.n_pool == 6 and result.n_labelled == 4
    assert "quick GA on the 4 D_opt labels" in result.weights_from
    names = [s.image_id for s in result.suggestions]
    assert len(names) == 3 and all(n in {f"im{i}.png" for i in range(4, 10)} for n in names)
    everything = suggest(project, tiny_itr, 6, cache=tmp_path / "cache")
    margins = [s.margin for s in everything.suggestions]
    assert margins == sorted(margins) and [s.image_id for s in everything.suggestions[:3]] == names


def test_studio_suggest_cli_lists_n_images(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    project = _project(tmp_path)
    out = subprocess.run(
        [sys.executable, "-m", "studio", "suggest", str(project.root), "-n", "2", "--no-progress"],
        capture_output=True,
        text=True,
        cwd=Path(__file__).parent.parent,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    lines = [line for line in out.stdout.splitlines() if "margin" in line and ". im" in line]
    assert len(lines) == 2, out.stdout
    assert "2 of 6 unlabelled images" in out.stdout and "random weights" in out.stdout
    bad = subprocess.run(
        [sys.executable, "-m", "studio", "suggest", str(project.root), "-n", "0"],
        capture_output=True,
        text=True,
        cwd=Path(__file__).parent.parent,
        timeout=120,
    )
    assert bad.returncode == 2 and "-n must be at least 1" in bad.stderr


def test_the_apps_loop_retunes_records_eval_accuracy_and_labels_next(tmp_path, tiny_itr):
    from studio.app.active_work import ActiveLoop

    project = _project(tmp_path)
    for e in project.images[4:6]:
        e.label, e.split = (1 if e.file.endswith(("4.png",)) else -1), "eval"
    loop = ActiveLoop()
    point = loop.retune(project, tiny_itr, cache=tmp_path / "cache")
    assert point.n_labels == 4
    w = loop.weights_for(project, tiny_itr)
    assert w is not None
    from studio.tuning.pipeline import collect

    data = collect(project, tiny_itr, cache=tmp_path / "cache")  # D_eval's accuracy of the loop's own weights
    assert point.eval_accuracy == float(data.eval.accuracy(w))
    best = loop.label_next(project, tiny_itr, cache=tmp_path / "cache")
    assert best.image_id in {f"im{i}.png" for i in range(6, 10)}  # an unlabelled one
    x, y = loop.series()
    assert list(x) == [4.0] and y[0] == 100 * point.eval_accuracy


def test_all_zero_weights_give_no_margin_and_rank_last():
    """A weight vector summing to 0 decides nothing (NaN scores): its margins are +inf, never 'most informative'."""
    b = np.array([[0.3, 0.2], [0.2, 0.3], [0.26, 0.25]])
    pool = Problem.itr(b, [1, -1, 1], [1, -1], [0, 0])
    assert np.all(np.isinf(active.margins(pool, np.zeros(2))))
    # one fold vector with no weight among two: the image order follows the fold that decides
    ranked = active.rank(pool, [np.ones(2), np.zeros(2)])
    assert all(np.isinf(s.margin) for s in ranked)  # the mean with an inf is inf: no fold margin is invented
    finite = active.rank(pool, np.ones(2))
    assert [s.row for s in finite] == [2, 0, 1] and finite[0].margin == pytest.approx(0.005)
