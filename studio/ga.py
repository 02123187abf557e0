"""The genetic algorithm over prompt weights (paper §2.3), with two engines behind one interface, and ONE / ALL.

`deap` is the faithful reference: DEAP's own `eaSimple`, `cxBlend`, `mutGaussian` and `selTournament`, with the
NumPy fitness called once per individual, as the paper ran it. `fast` runs the same operators with the same
probabilities on a NumPy population matrix, so a run of the paper's size (300 × 1000) takes a fraction of a second
and the studio can re-tune while the user watches. The two do not draw the same random numbers, so their
trajectories differ for the same seed; they sample the same distributions.

Both report every generation through a callback, keep the history, and stop when `stop` says so, returning the
best individual seen so far (DEAP's hall of fame).
"""

from __future__ import annotations

import math
import random
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields
from typing import Any

import numpy as np

from studio.objective import Problem

ENGINES = ("fast", "deap")

# Per-gene probability of DEAP's mutGaussian, which the paper does not give. 0.05 is the value in DEAP's own
# examples; at N_Q = 80 it moves about 4 weights of a mutated individual. With σ = √0.1 ≈ 0.32, a third of the
# weight range, mutating many more genes at once would mostly scramble a good individual rather than refine it.
# On the planted problems (studio.bench.ga, paper settings, 4 seeds) 0.05, 0.1 and 0.2 reached the same fitness
# within noise, while 1/N_Q (0.0125) and 0.5 did worse.
DEFAULT_INDPB = 0.05


@dataclass(frozen=True)
class GASettings:
    """The paper's GA settings; the ones it leaves open are `cx_alpha` and `mut_indpb` (see DEFAULT_INDPB)."""

    population: int = 300
    generations: int = 1000
    cxpb: float = 0.5
    cx_alpha: float = 0.5
    mutpb: float = 0.2
    mut_mu: float = 0.0
    mut_sigma: float = math.sqrt(0.1)
    mut_indpb: float = DEFAULT_INDPB
    tournament: int = 5

    def __post_init__(self) -> None:
        for name in ("population", "generations", "tournament"):
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or isinstance(value, bool):
                raise ValueError(f"GA setting {name} must be an integer, got {value!r}")
        if self.population < 2:
            raise ValueError(f"GA population must be at least 2, got {self.population}")
        if self.generations < 0:
            raise ValueError(f"GA generations must be 0 or more, got {self.generations}")
        if self.tournament < 1:
            raise ValueError(f"GA tournament size must be at least 1, got {self.tournament}")
        for name in ("cxpb", "mutpb", "mut_indpb"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0.0 <= value <= 1.0):
                raise ValueError(f"GA setting {name} is a probability in [0, 1], got {value!r}")
        for name in ("cx_alpha", "mut_sigma"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"GA setting {name} must be a finite number ≥ 0, got {value!r}")
        if not (isinstance(self.mut_mu, (int, float)) and math.isfinite(self.mut_mu)):
            raise ValueError(f"GA setting mut_mu must be a finite number, got {self.mut_mu!r}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> GASettings:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown GA settings: {', '.join(unknown)} (known: {', '.join(sorted(known))})")
        return cls(**data)


@dataclass(frozen=True)
class Progress:
    """What the callback gets after each generation (0 is the initial population)."""

    generation: int
    best: float  # best fitness ever seen (hall of fame)
    mean: float  # mean fitness of this generation's population, over the finite values
    best_weights: np.ndarray


@dataclass
class GAResult:
    best_weights: np.ndarray
    best_fitness: float
    history: list[tuple[int, float, float]] = field(default_factory=list)  # (generation, best, mean)
    engine: str = "fast"
    seed: int = 0
    settings: GASettings = field(default_factory=GASettings)
    generations_run: int = 0
    stopped: bool = False
    seconds: float = 0.0


Callback = Callable[[Progress], None]
Stop = Callable[[], bool] | threading.Event | None


def optimise(
    problem: Problem,
    engine: str = "fast",
    settings: GASettings | None = None,
    seed: int = 0,
    callback: Callback | None = None,
    stop: Stop = None,
) -> GAResult:
    """Maximise E over weights in [0, 1]^N_Q; `stop` (an Event or a callable) is checked before each generation."""
    settings = settings or GASettings()
    if engine not in ENGINES:
        raise ValueError(f"unknown GA engine {engine!r}; choose one of {', '.join(ENGINES)}")
    if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
        raise ValueError(f"GA seed must be a non-negative integer, got {seed!r}")
    should_stop = _stop_checker(stop)
    run = _run_fast if engine == "fast" else _run_deap
    t0 = time.perf_counter()
    result = run(problem, settings, int(seed), callback, should_stop)
    result.seconds = time.perf_counter() - t0
    result.engine = engine
    result.seed = int(seed)
    result.settings = settings
    return result


def _stop_checker(stop: Stop) -> Callable[[], bool]:
    if stop is None:
        return lambda: False
    if isinstance(stop, threading.Event):
        return stop.is_set
    if callable(stop):
        return lambda: bool(stop())
    raise TypeError(f"stop must be a threading.Event or a callable, got {type(stop).__name__}")


def _finite_mean(values: np.ndarray) -> float:
    total = float(values.sum())
    if math.isfinite(total):
        return total / values.size
    finite = values[np.isfinite(values)]
    return float(finite.mean()) if finite.size else float("nan")


# ---- engine: fast ---------------------------------------------------------------------------------------------


def _bernoulli_positions(rng: np.random.Generator, total: int, p: float) -> np.ndarray:
    """Sorted positions in [0, total), each chosen independently with probability p.

    Walks the range with geometric gaps: the same distribution as `rng.random(total) < p`, for about `total · p`
    variates instead of `total`.
    """
    if p <= 0.0 or total <= 0:
        return np.empty(0, dtype=np.int64)
    if p >= 1.0:
        return np.arange(total, dtype=np.int64)
    expected = total * p
    rate = -math.log1p(-p)  # floor(E / rate) + 1 is geometric with success probability p when E ~ Exp(1)

    def walk(k: int, start: float) -> np.ndarray:
        gaps = rng.standard_exponential(k)
        gaps /= rate
        np.floor(gaps, out=gaps)
        gaps += 1.0
        pos = np.cumsum(gaps)
        pos += start
        return pos

    pos = walk(int(expected + 6.0 * math.sqrt(expected) + 16), 0.0)
    while pos[-1] <= total:  # rare: walk on until the walk leaves the range
        pos = np.concatenate([pos, walk(int(expected) // 4 + 16, float(pos[-1]))])
    pos = pos[: np.searchsorted(pos, total, side="right")].astype(np.int64)
    pos -= 1
    return pos


@dataclass
class _Block:
    """Every random decision of a run of generations that does not depend on the population's fitness."""

    aspirants: np.ndarray  # (G, P, tournament) indices for selTournament
    n_cross: np.ndarray  # (G,) crossing pairs per generation, K ~ Binomial(P // 2, cxpb)
    gamma: np.ndarray  # cxBlend's γ ~ U(−α, 1 + α), K_g × N_Q per generation, concatenated
    gamma_at: np.ndarray  # (G + 1,) offsets into gamma
    mut_flat: np.ndarray  # flat (row · N_Q + gene) positions that mutGaussian moves, concatenated
    mut_noise: np.ndarray  # the Gaussian steps for them
    mut_at: np.ndarray  # (G + 1,) offsets into mut_flat / mut_noise


_ZERO, _ONE = np.float32(0.0), np.float32(1.0)


def _draw_block(rng: np.random.Generator, s: GASettings, n: int, gens: int) -> _Block:
    pop = s.population
    aspirants = rng.integers(0, pop, size=(gens, pop, s.tournament))
    n_cross = rng.binomial(pop // 2, s.cxpb, size=gens)
    gamma_at = np.zeros(gens + 1, dtype=np.int64)
    np.cumsum(n_cross * n, out=gamma_at[1:])
    gamma = rng.random(int(gamma_at[-1]), dtype=np.float32)
    gamma *= np.float32(1.0 + 2.0 * s.cx_alpha)
    gamma -= np.float32(s.cx_alpha)
    # Mutated individuals: Bernoulli(mutpb) per row; their genes: Bernoulli(indpb), over all rows of the block.
    gen_idx, row_idx = np.nonzero(rng.random((gens, pop)) < s.mutpb)
    pos = _bernoulli_positions(rng, row_idx.size * n, s.mut_indpb)
    seg, col = np.divmod(pos, n)
    mut_flat = row_idx[seg] * n + col
    mut_at = np.searchsorted(gen_idx[seg], np.arange(gens + 1))
    mut_noise = rng.standard_normal(pos.size, dtype=np.float32)
    mut_noise *= np.float32(s.mut_sigma)
    mut_noise += np.float32(s.mut_mu)
    return _Block(aspirants, n_cross, gamma, gamma_at, mut_flat, mut_noise, mut_at)


def _run_fast(
    problem: Problem, s: GASettings, seed: int, callback: Callback | None, should_stop: Callable[[], bool]
) -> GAResult:
    """varAnd / eaSimple on a population matrix, with the same operators and probabilities as DEAP.

    Offspring are independent tournament winners, so which pairs cross is exchangeable: the K ~ Binomial(P/2,
    cxpb) crossing pairs are taken to be the first K, which makes crossover in-place strided slices. Mutated
    individuals are an independent Bernoulli(mutpb) choice of rows, their genes Bernoulli(indpb). Every random
    number that does not depend on fitness is drawn ahead for a block of generations. The population is float32
    (weights in [0, 1] need no more for selection), while the hall of fame, the history's best and the result carry
    the float64 E of their weights: a margin at float32's rounding level cannot overstate them. The whole population is
    evaluated each generation: at these sizes one matrix product costs the same for 180 rows as for 300, and
    skipping the bookkeeping of unchanged rows is the cheaper choice.
    """
    rng = np.random.default_rng(seed)
    pop, n = s.population, problem.n_prompts
    rows = np.arange(pop)
    gens_per_block = 64

    def exact(w: np.ndarray) -> float:
        return float(problem.fitness(w.astype(np.float64)[None])[0])

    x = rng.random((pop, n), dtype=np.float32)
    fit = problem.fitness(x)
    b = int(np.argmax(fit))
    best_w = x[b].astype(np.float64)
    best_fit = exact(best_w)
    history = [(0, best_fit, _finite_mean(fit))]
    if callback is not None:
        callback(Progress(0, best_fit, history[0][2], best_w.copy()))

    gen = 0
    stopped = False
    at = gens_per_block
    for gen in range(1, s.generations + 1):
        if should_stop():
            stopped = True
            gen -= 1
            break
        if at == gens_per_block:
            blk = _draw_block(rng, s, n, min(gens_per_block, s.generations - gen + 1))
            at = 0

        # selTournament: the fittest of `tournament` random picks (the first of equals, as Python's max).
        aspirants = blk.aspirants[at]
        y = x[aspirants[rows, np.argmax(fit[aspirants], axis=1)]]

        # cxBlend on the crossing pairs (0, 1), (2, 3), …, then clip.
        k = int(blk.n_cross[at])
        if k:
            head = y[: 2 * k]
            x1, x2 = head[0::2], head[1::2]
            step = x2 - x1
            step *= blk.gamma[blk.gamma_at[at] : blk.gamma_at[at + 1]].reshape(k, n)
            x1 += step  # (1 − γ) x1 + γ x2
            x2 -= step  # γ x1 + (1 − γ) x2
            np.clip(head, _ZERO, _ONE, out=head)

        # mutGaussian, then clip.
        lo, hi = blk.mut_at[at], blk.mut_at[at + 1]
        if hi > lo:
            flat = blk.mut_flat[lo:hi]
            y_flat = y.reshape(-1)
            vals = y_flat[flat]
            vals += blk.mut_noise[lo:hi]
            np.clip(vals, _ZERO, _ONE, out=vals)
            y_flat[flat] = vals
        at += 1

        fit = problem.fitness(y)
        x = y
        b = int(np.argmax(fit))
        # float32 can miscount an image whose margin is at its rounding level (real similarities differ in the
        # 7th digit), so a claimed improvement is checked in float64 before it enters the hall of fame.
        if fit[b] > best_fit:
            candidate = exact(x[b])
            if candidate > best_fit:
                best_fit, best_w = candidate, x[b].astype(np.float64)
        mean = _finite_mean(fit)
        history.append((gen, best_fit, mean))
        if callback is not None:
            callback(Progress(gen, best_fit, mean, best_w.copy()))

    # The population and its fitness are float32; the hall of fame and the history carry float64 E.
    return GAResult(
        best_weights=best_w, best_fitness=best_fit, history=history, generations_run=gen, stopped=stopped
    )


# ---- engine: deap ---------------------------------------------------------------------------------------------

_FITNESS = "StudioFitnessMax"
_INDIVIDUAL = "StudioIndividual"


def _deap_types() -> Any:
    from deap import base, creator

    if not hasattr(creator, _FITNESS):
        creator.create(_FITNESS, base.Fitness, weights=(1.0,))
    if not hasattr(creator, _INDIVIDUAL):
        creator.create(_INDIVIDUAL, list, fitness=getattr(creator, _FITNESS))
    return getattr(creator, _INDIVIDUAL)


def _clipped(operator: Callable) -> Callable:
    """Decorator for DEAP operators: keep every gene of the returned individuals inside [0, 1]."""

    def wrapper(*args: Any, **kwargs: Any) -> Any:
        individuals = operator(*args, **kwargs)
        for ind in individuals:
            for i, v in enumerate(ind):
                if v < 0.0:
                    ind[i] = 0.0
                elif v > 1.0:
                    ind[i] = 1.0
        return individuals

    return wrapper


def _run_deap(
    problem: Problem, s: GASettings, seed: int, callback: Callback | None, should_stop: Callable[[], bool]
) -> GAResult:
    try:
        from deap import algorithms, base, tools
    except ImportError as err:  # pragma: no cover - deap is in the studio extra
        raise RuntimeError("the deap engine needs DEAP: pip install 'state-studio[studio]'") from err

    individual = _deap_types()
    # DEAP's operators draw from the `random` module; seed it for this run and give the caller its state back.
    saved = random.getstate()
    random.seed(seed)
    try:
        tb = base.Toolbox()
        tb.register("attr", random.random)
        tb.register("individual", tools.initRepeat, individual, tb.attr, n=problem.n_prompts)
        tb.register("population", tools.initRepeat, list, tb.individual)
        tb.register("evaluate", lambda ind: (problem.fitness_one(ind),))
        tb.register("mate", tools.cxBlend, alpha=s.cx_alpha)
        tb.register("mutate", tools.mutGaussian, mu=s.mut_mu, sigma=s.mut_sigma, indpb=s.mut_indpb)
        tb.register("select", tools.selTournament, tournsize=s.tournament)
        tb.decorate("mate", _clipped)
        tb.decorate("mutate", _clipped)

        population = tb.population(n=s.population)
        hof = tools.HallOfFame(1)
        reporter = _DeapReporter(hof, callback, should_stop)
        try:
            algorithms.eaSimple(
                population,
                tb,
                s.cxpb,
                s.mutpb,
                ngen=s.generations,
                stats=reporter,
                halloffame=hof,
                verbose=False,
            )
        except _Stopped:
            pass
    finally:
        random.setstate(saved)
    return GAResult(
        best_weights=np.asarray(hof[0], dtype=np.float64),
        best_fitness=float(hof[0].fitness.values[0]),
        history=reporter.history,
        generations_run=reporter.history[-1][0],
        stopped=reporter.stopped,
    )


class _Stopped(Exception):
    """Raised from inside eaSimple to end the run; population and hall of fame are complete at that point."""


class _DeapReporter:
    """Stands in for deap.tools.Statistics: eaSimple calls `compile(population)` once per generation (0 first),
    after evaluation and the hall-of-fame update. That is where the run reports, and where it can stop."""

    fields: list[str] = []  # eaSimple builds its logbook header from these

    def __init__(self, hof: Any, callback: Callback | None, should_stop: Callable[[], bool]) -> None:
        self.hof, self.callback, self.should_stop = hof, callback, should_stop
        self.history: list[tuple[int, float, float]] = []
        self.stopped = False

    def compile(self, population: list) -> dict:
        gen = len(self.history)
        best = self.hof[0].fitness.values[0]
        mean = _finite_mean(
            np.fromiter((ind.fitness.values[0] for ind in population), float, len(population))
        )
        self.history.append((gen, best, mean))
        if self.callback is not None:
            self.callback(Progress(gen, best, mean, np.asarray(self.hof[0], dtype=np.float64)))
        if self.should_stop():
            self.stopped = True
            raise _Stopped
        return {}


# ---- ONE and ALL -----------------------------------------------------------------------------------------------


def all_weights(problem: Problem) -> np.ndarray:
    """ALL: every prompt with the same weight (no optimisation)."""
    return np.ones(problem.n_prompts, dtype=np.float64)


def one_candidates(problem: Problem) -> np.ndarray:
    """The candidates of ONE, one row each: each prompt alone (VQA) or each pair alone (ITR).

    ITR prompts without a pair id are grouped by polarity only when both polarities exist: a candidate of one
    polarity alone would predict one class for every image, so lone prompts (and one-member pairs) are
    completed with every unpaired prompt of the other polarity. Rows follow the first appearance of each group,
    so ties break towards the earlier prompt.
    """
    n = problem.n_prompts
    if problem.kind == "vqa":
        return np.eye(n, dtype=np.float64)
    groups: dict[int, list[int]] = {}
    order: list[list[int]] = []
    for i, pair in enumerate(problem.pairs.tolist()):
        if pair < 0:
            order.append([i])
        elif pair in groups:
            groups[pair].append(i)
        else:
            groups[pair] = [i]
            order.append(groups[pair])
    pol = problem.polarity
    unpaired = {sign: [i for i in range(n) if problem.pairs[i] < 0 and pol[i] == sign] for sign in (1, -1)}
    rows = []
    for members in order:
        signs = {int(pol[i]) for i in members}
        if len(signs) == 1:  # one polarity only: add the other polarity's singles, or drop the candidate
            (sign,) = signs
            partners = unpaired[-sign]
            if not partners:
                continue
            members = sorted({*members, *partners})
        rows.append(members)
    if not rows:  # every prompt has the same polarity: nothing better to offer than each prompt alone
        rows = [[i] for i in range(n)]
    cand = np.zeros((len(rows), n), dtype=np.float64)
    for row, members in enumerate(rows):
        cand[row, members] = 1.0
    return cand


def one_weights(problem: Problem) -> np.ndarray:
    """ONE: the single prompt (ITR: the single pair) whose E on this problem is highest."""
    cand = one_candidates(problem)
    return cand[int(np.argmax(problem.fitness(cand)))].copy()
