"""The GA engines, ONE and ALL, on planted problems where the right answer is known."""

from __future__ import annotations

import math
import random
import statistics
import threading

import numpy as np
import pytest

from studio.bench.ga import planted_itr, planted_vqa
from studio.tuning.ga import (
    GASettings,
    Progress,
    all_weights,
    one_candidates,
    one_weights,
    optimise,
    optimise_many,
)
from studio.tuning.ga_fast import _bernoulli_positions
from studio.tuning.objective import Problem

SMALL = GASettings(population=40, generations=30)


def test_defaults_are_the_papers_settings():
    s = GASettings()
    assert (s.population, s.generations, s.tournament) == (300, 1000, 5)
    assert (s.cxpb, s.cx_alpha, s.mutpb, s.mut_mu) == (0.5, 0.5, 0.2, 0.0)
    assert s.mut_sigma == pytest.approx(math.sqrt(0.1))
    assert 0 < s.mut_indpb < 1
    assert GASettings.from_dict(s.to_dict()) == s


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"population": 1}, "population"),
        ({"generations": -1}, "generations"),
        ({"cxpb": 1.5}, "cxpb"),
        ({"mut_sigma": -0.1}, "mut_sigma"),
        ({"population": 10.0}, "integer"),
    ],
)
def test_bad_settings_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        GASettings(**kwargs)


def test_unknown_setting_and_engine_are_refused():
    with pytest.raises(ValueError, match="unknown GA settings: popsize"):
        GASettings.from_dict({"popsize": 3})
    with pytest.raises(ValueError, match="unknown GA engine 'cma'"):
        optimise(planted_itr(n_opt=4, n_eval=2, n_pairs=8).opt, "cma")


def test_all_and_one_equal_hand_computed_values_itr():
    # Pair 0 is informative, pair 1 points the wrong way, prompt 4 has no pair.
    b = np.array(
        [
            [0.30, 0.20, 0.20, 0.30, 0.26],  # +1 image
            [0.20, 0.30, 0.30, 0.21, 0.24],  # −1 image
        ]
    )
    p = Problem.itr(b, [1, -1], [1, -1, 1, -1, 1], [0, 0, 1, 1, None])
    assert all_weights(p).tolist() == [1.0] * 5
    # prompt 4 alone (+1 only) would call every image +1; with no unpaired −1 prompt to join it, it is no candidate
    np.testing.assert_array_equal(one_candidates(p), [[1, 1, 0, 0, 0], [0, 0, 1, 1, 0]])
    # ALL: b_w = (0.30 − 0.20 + 0.20 − 0.30 + 0.26)/5 = 0.052 and −(0.20 − 0.30 + 0.30 − 0.21 + 0.24)/5 = −0.046.
    assert p.fitness(all_weights(p)[None])[0] == pytest.approx(1 + 0.01 * (0.052 - 0.046))
    # ONE: pair 0 gives 0.05 and 0.05 → E = 2.001; pair 1: −0.05, −0.045; prompt 4 alone: 0.26, −0.24.
    assert one_weights(p).tolist() == [1, 1, 0, 0, 0]
    assert p.fitness(one_weights(p)[None])[0] == pytest.approx(2 + 0.01 * 0.1)


def test_one_is_a_single_question_for_vqa():
    s = [[0.6, 0.9, 0.2], [0.5, 0.3, 0.8]]  # image 0 is +1, image 1 is −1
    p = Problem.vqa(s, np.ones((2, 3), bool), [1, -1], pairs=[0, 0, 1])
    # Question 1 alone: a = 0.9 and 0.7 → E = 2.016; question 0: 0.6 and 0.5 → 1.011; question 2: 0.2, 0.2.
    assert one_weights(p).tolist() == [0, 1, 0]
    assert p.fitness(one_weights(p)[None])[0] == pytest.approx(2 + 0.01 * 1.6)
    assert p.fitness(all_weights(p)[None])[0] == pytest.approx(1 + 0.01 * (1.7 / 3 + 1.4 / 3))


@pytest.mark.parametrize("engine", ["fast", "deap"])
def test_same_seed_same_run_other_seed_other_run(engine):
    p = planted_itr(n_opt=10, n_eval=2, n_pairs=8, seed=1).opt
    s = GASettings(population=20, generations=8)
    a, b, c = (optimise(p, engine, s, seed=k) for k in (7, 7, 8))
    np.testing.assert_array_equal(a.best_weights, b.best_weights)
    assert a.history == b.history
    assert a.history != c.history


def test_deap_engine_leaves_the_global_random_state_alone():
    random.seed(123)
    expected = random.random()
    random.seed(123)
    optimise(
        planted_itr(n_opt=6, n_eval=2, n_pairs=8, seed=2).opt,
        "deap",
        GASettings(population=10, generations=3),
    )
    assert random.random() == expected


@pytest.mark.parametrize("engine", ["fast", "deap"])
def test_history_callback_and_weights_in_range(engine):
    p = planted_vqa(n_opt=12, n_eval=2, n_questions=16, seed=3).opt
    seen: list[Progress] = []
    r = optimise(p, engine, SMALL, seed=0, callback=seen.append)
    assert [g.generation for g in seen] == list(range(SMALL.generations + 1))
    assert [h[0] for h in r.history] == list(range(SMALL.generations + 1))
    bests = [h[1] for h in r.history]
    assert bests == sorted(bests)  # the hall of fame never gets worse
    assert bests[-1] == seen[-1].best
    assert r.best_fitness == pytest.approx(bests[-1], abs=1e-5)  # fast: float32 history, float64 result
    assert all(h[2] <= h[1] + 1e-12 for h in r.history)
    assert r.best_fitness == pytest.approx(float(p.fitness(r.best_weights[None])[0]), abs=1e-12)
    assert r.best_weights.dtype == np.float64 and seen[-1].best_weights.dtype == np.float64
    assert r.best_weights.min() >= 0.0 and r.best_weights.max() <= 1.0
    assert (r.engine, r.generations_run, r.stopped) == (engine, SMALL.generations, False)


@pytest.mark.parametrize("engine", ["fast", "deap"])
def test_stop_half_way_returns_the_best_so_far(engine):
    p = planted_itr(n_opt=12, n_eval=2, n_pairs=10, seed=4).opt
    stop = threading.Event()
    seen: list[Progress] = []

    def on_generation(progress: Progress) -> None:
        seen.append(progress)
        if progress.generation == 10:
            stop.set()

    r = optimise(
        p, engine, GASettings(population=30, generations=1000), seed=1, callback=on_generation, stop=stop
    )
    assert r.stopped and r.generations_run == 10
    assert len(r.history) == 11
    assert max(h[1] for h in r.history) == seen[-1].best
    assert r.best_fitness == pytest.approx(seen[-1].best, abs=1e-5)
    np.testing.assert_array_equal(r.best_weights, seen[-1].best_weights)
    # A callable works as well as an Event, and stopping before the first generation keeps generation 0.
    r0 = optimise(p, engine, GASettings(population=30, generations=5), seed=1, stop=lambda: True)
    assert r0.stopped and r0.generations_run == 0 and len(r0.history) == 1


def test_fast_reaches_at_least_the_fitness_of_deap():
    s = GASettings(population=50, generations=80)
    seeds = range(5)
    for planted in (
        planted_itr(n_opt=16, n_eval=2, n_pairs=20, seed=5),
        planted_vqa(n_opt=16, n_eval=2, seed=6),
    ):
        p = planted.opt
        fast = statistics.median(optimise(p, "fast", s, seed=k).best_fitness for k in seeds)
        deap = statistics.median(optimise(p, "deap", s, seed=k).best_fitness for k in seeds)
        baseline = float(p.fitness(all_weights(p)[None])[0])
        assert deap > baseline  # the problem is one the GA can improve on
        # Equal or better in the number of images right; the α/β tie-breaker (≤ 0.01 · N_V) may differ by noise.
        assert math.floor(fast) >= math.floor(deap), (fast, deap)
        assert fast >= deap - 0.01 * p.n_images, (fast, deap)


def test_ga_finds_the_planted_prompts():
    planted = planted_vqa(n_opt=20, n_eval=2, n_questions=40, n_informative=3, n_misleading=5, seed=7)
    r = optimise(planted.opt, "fast", GASettings(population=100, generations=150), seed=0)
    w = r.best_weights
    noisy = np.setdiff1d(np.arange(40), np.r_[planted.informative, planted.misleading])
    assert w[planted.informative].mean() > 2 * w[planted.misleading].mean()
    assert w[planted.informative].mean() > w[noisy].mean()
    assert planted.opt.accuracy(w) == 1.0


def test_bernoulli_positions_have_the_bernoulli_distribution():
    rng = np.random.default_rng(0)
    total, p, trials = 400, 0.05, 3000
    counts = np.zeros(total)
    sizes = []
    for _ in range(trials):
        pos = _bernoulli_positions(rng, total, p)
        assert np.all(np.diff(pos) > 0) and (pos.size == 0 or (pos[0] >= 0 and pos[-1] < total))
        counts[pos] += 1
        sizes.append(pos.size)
    assert statistics.mean(sizes) == pytest.approx(total * p, rel=0.03)
    assert statistics.pvariance(sizes) == pytest.approx(total * p * (1 - p), rel=0.1)
    # Each position equally likely: the first and the last hundred are chosen about as often.
    assert counts[:100].sum() == pytest.approx(counts[-100:].sum(), rel=0.08)
    assert _bernoulli_positions(rng, 10, 1.0).tolist() == list(range(10))
    assert _bernoulli_positions(rng, 10, 0.0).size == 0


def test_fast_history_reports_exact_fitness_even_when_float32_margins_mislead():
    """Real ITR similarities differ in the 7th digit between prompts: float32 may miscount such an image, but the
    hall of fame and the history must carry the float64 E of the weights they report."""
    rng = np.random.default_rng(5)
    n_v, n_q = 20, 16
    b = 0.25 + 3e-8 * rng.standard_normal((n_v, n_q))  # margins at float32's rounding level
    labels = np.repeat([1, -1], n_v // 2)
    polarity = np.tile([1, -1], n_q // 2)
    problem = Problem.itr(b, labels, polarity, pairs=np.repeat(np.arange(n_q // 2), 2))
    seen = []
    result = optimise(
        problem,
        engine="fast",
        settings=GASettings(population=60, generations=60),
        seed=1,
        callback=seen.append,
    )
    for progress in seen:
        exact = float(problem.fitness(np.asarray(progress.best_weights, dtype=np.float64)[None])[0])
        assert exact == progress.best, progress.generation
    assert result.best_fitness == seen[-1].best


# --- the two engines sample the same distributions -------------------------------------------------------------
# Their random streams differ, so single runs cannot be compared; statistics over many seeds can. Each test also
# runs a negative control (the fast engine with one operator changed) to show that it would see a difference.


def _gene_stats(result) -> np.ndarray:
    """Per run: mean, variance, share exactly at 0 and share exactly at 1 of every gene of the last population."""
    x = result.population
    return np.array([x.mean(), x.var(), np.mean(x == 0.0), np.mean(x == 1.0)])


def _differ(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per column, how many standard errors apart the means of two samples of runs are."""
    se = np.sqrt(a.var(axis=0, ddof=1) / len(a) + b.var(axis=0, ddof=1) / len(b))
    return np.abs(a.mean(axis=0) - b.mean(axis=0)) / np.maximum(se, 1e-12)


def test_on_flat_fitness_both_engines_leave_the_same_gene_distribution():
    # Every individual scores E = 0: selection picks at random, and what is left is crossover, mutation and
    # clipping. After a few generations genes pile up at exactly 0 and 1 (clipped blends and steps).
    flat = Problem.itr(np.zeros((4, 12)), [1, -1, 1, -1], np.tile([1, -1], 6))
    s = GASettings(population=60, generations=6, mut_indpb=0.3)
    seeds = range(80)
    deap = np.array([_gene_stats(optimise(flat, "deap", s, seed=k)) for k in seeds])
    fast = np.array([_gene_stats(optimise(flat, "fast", s, seed=k)) for k in seeds])
    assert deap[:, 2].mean() > 0.02 and deap[:, 3].mean() > 0.02  # the clipped mass is there to compare
    assert np.all(_differ(deap, fast) < 4.0), (deap.mean(axis=0), fast.mean(axis=0))
    # Negative controls: a narrower blend, or no mutation, is seen.
    for changed in (
        GASettings(population=60, generations=6, mut_indpb=0.3, cx_alpha=0.25),
        GASettings(population=60, generations=6, mut_indpb=0.3, mutpb=0.0),
    ):
        other = np.array([_gene_stats(optimise(flat, "fast", changed, seed=k)) for k in seeds])
        assert np.any(_differ(deap, other) > 5.0), changed


def test_on_a_planted_problem_both_engines_climb_alike_over_seeds():
    # Selection pressure too: the population's mean fitness per generation, averaged over seeds, follows the same
    # curve, and so do the genes of the informative and the misleading questions.
    planted = planted_vqa(n_opt=16, n_eval=2, n_questions=20, n_informative=3, n_misleading=3, seed=11)
    p = planted.opt
    s = GASettings(population=50, generations=12)
    gens = [1, 2, 4, 8, 12]

    def sample(engine: str, settings: GASettings) -> np.ndarray:
        rows = []
        for k in range(30):
            r = optimise(p, engine, settings, seed=k)
            mean_fit = [r.history[g][2] for g in gens]
            x = r.population
            rows.append([*mean_fit, x[:, planted.informative].mean(), x[:, planted.misleading].mean()])
        return np.array(rows)

    deap, fast = sample("deap", s), sample("fast", s)
    assert deap[:, -1].mean() < deap[:, -2].mean()  # the GA has learnt something to compare
    assert np.all(_differ(deap, fast) < 4.0), (deap.mean(axis=0), fast.mean(axis=0))
    weaker = sample("fast", GASettings(population=50, generations=12, tournament=2))
    assert np.any(_differ(deap, weaker) > 5.0)


@pytest.mark.parametrize("engine", ["fast", "deap"])
def test_runs_made_together_are_the_runs_made_alone(engine):
    # optimise_many (the k-fold runs of studio eval at once) gives each problem what optimise gives it: the same
    # history and weights for the same seed, also when the problems differ in their images or size.
    planted = planted_itr(n_opt=12, n_eval=2, n_pairs=10, seed=8)
    p = planted.opt
    problems = [p.subset(np.setdiff1d(np.arange(12), [i, i + 6])) for i in range(3)] + [p]
    s = GASettings(population=30, generations=70)  # more than one block of draws
    seen: list[list[int]] = [[] for _ in problems]
    together = optimise_many(
        problems,
        engine,
        s,
        seeds=[3, 4, 5, 6],
        callbacks=[lambda g, i=i: seen[i].append(g.generation) for i in range(4)],
    )
    for i, (problem, seed) in enumerate(zip(problems, [3, 4, 5, 6], strict=True)):
        alone = optimise(problem, engine, s, seed=seed)
        assert together[i].history == alone.history
        np.testing.assert_array_equal(together[i].best_weights, alone.best_weights)
        np.testing.assert_array_equal(together[i].population, alone.population)
        assert together[i].seed == seed and seen[i] == list(range(71))
    with pytest.raises(ValueError, match="one seed and one callback per problem"):
        optimise_many(problems, engine, s, seeds=[1])
