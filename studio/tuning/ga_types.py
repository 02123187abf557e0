"""What both GA engines share: the settings, the per-generation report, the result.

Its own module so that the DEAP engine (ga.py) and the vectorised one (ga_fast.py) both import it and neither
imports the other's types back.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields
from typing import Any

import numpy as np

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
    population: np.ndarray | None = field(default=None, repr=False)  # (P, N_Q) float64, the last generation


Callback = Callable[[Progress], None]


def finite_mean(values: np.ndarray) -> float:
    """The mean over the finite values: one NaN fitness must not hide a generation's mean."""
    total = float(values.sum())
    if math.isfinite(total):
        return total / values.size
    finite = values[np.isfinite(values)]
    return float(finite.mean()) if finite.size else float("nan")
