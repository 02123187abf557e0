"""Fresh-draw error and coverage of abstention-band rules on planted margins (issue 10 follow-up).

The band is chosen on the same ~20 out-of-fold images it is judged on; this measures what it errs on images it
has not seen. m | y ~ N(y·μ, 1), equal priors, 20 images per fit, calibrated on them (studio.decision's
fit_calibration), then each rule's band is applied to 2000 fresh draws. Used by tests/test_decision.py and, as a
table of the candidate rules, by `PYTHONPATH=. python tests/band_rules.py [seeds]`.
"""

from __future__ import annotations

import sys
from collections.abc import Callable

import numpy as np

from studio import decision as dec

#: a rule's statistic for one candidate band: (answered k, counted errors e, mean(min(p, 1 − p)), n) → error
Stat = Callable[[int, int, float, int], float]


def narrowest(p: np.ndarray, y: np.ndarray, stat: Stat, target: float) -> float:
    """The half-width h of the narrowest band whose `stat` meets target (else the lowest stat's): a rule."""
    conf = np.abs(p - 0.5)
    wrong = np.where(p > 0.5, 1, -1) != y
    expected = np.minimum(p, 1.0 - p)
    best: tuple[float, float] | None = None
    for h in np.unique(np.concatenate([[0.0], conf])):
        a = conf > h
        k = int(a.sum())
        if k == 0:
            continue
        s = stat(k, int((wrong & a).sum()), float(expected[a].mean()), p.size)
        if s <= target:
            return float(h)
        if best is None or s < best[0]:
            best = (s, float(h))
    return 0.0 if best is None else best[1]


def count_only(p: np.ndarray, y: np.ndarray, target: float) -> float:
    """The rule before this follow-up: counted errors on the answered images alone."""
    return narrowest(p, y, lambda k, e, m, n: e / k, target)


def library(p: np.ndarray, y: np.ndarray, target: float) -> float:
    """studio.decision.choose_band as it stands."""
    return dec.choose_band(p, y, target).half_width


RULES: dict[str, Callable[[np.ndarray, np.ndarray, float], float]] = {
    "count e/k (before)": count_only,
    "p's expectation mean(min(p,1-p))": lambda p, y, t: narrowest(p, y, lambda k, e, m, n: m, t),
    "max(e/k, expectation) (choose_band)": library,
    "smoothed (e+1)/(k+2)": lambda p, y, t: narrowest(p, y, lambda k, e, m, n: (e + 1) / (k + 2), t),
    "Jeffreys (e+0.5)/(k+1)": lambda p, y, t: narrowest(p, y, lambda k, e, m, n: (e + 0.5) / (k + 1), t),
    "CRC, joint risk (e+1)/(n+1)": lambda p, y, t: narrowest(p, y, lambda k, e, m, n: (e + 1) / (n + 1), t),
}


def fresh_draws(
    rules: dict[str, Callable[[np.ndarray, np.ndarray, float], float]],
    *,
    seeds: int = 300,
    mu: float = 1.0,
    n: int = 20,
    target: float = dec.TARGET_ERROR,
    fresh: int = 2000,
) -> dict[str, tuple[float, float, float]]:
    """Per rule: (mean fresh-draw error over seeds that answer something, its standard error, mean coverage)."""
    err: dict[str, list[float]] = {r: [] for r in rules}
    cov: dict[str, list[float]] = {r: [] for r in rules}
    for seed in range(seeds):
        rng = np.random.default_rng(seed)
        y = np.where(np.arange(n) < n // 2, 1, -1)
        m = rng.normal(mu * y, 1.0)
        cal = dec.fit_calibration(m, y)
        p = cal.p(m)
        y2 = np.where(rng.random(fresh) < 0.5, 1, -1)
        p2 = cal.p(rng.normal(mu * y2, 1.0))
        wrong2, conf2 = np.where(p2 > 0.5, 1, -1) != y2, np.abs(p2 - 0.5)
        for name, rule in rules.items():
            answered = conf2 > rule(p, y, target)
            cov[name].append(float(answered.mean()))
            if answered.any():
                err[name].append(float(wrong2[answered].mean()))
    return {
        r: (float(np.mean(err[r])), float(np.std(err[r]) / np.sqrt(len(err[r]))), float(np.mean(cov[r])))
        for r in rules
    }


def main(argv: list[str]) -> None:
    seeds = int(argv[0]) if argv else 300
    for mu in (1.0, 0.5, 1.5):
        print(f"\nμ = {mu}, 20 images per fit, {seeds} seeds, target 5 %")
        print(f"{'rule':38s} {'fresh error':>14s} {'coverage':>9s}")
        for name, (e, se, c) in fresh_draws(RULES, seeds=seeds, mu=mu).items():
            print(f"{name:38s} {100 * e:7.1f} ± {100 * se:3.1f} % {100 * c:7.0f} %")


if __name__ == "__main__":
    main(sys.argv[1:])
