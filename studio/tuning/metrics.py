"""How good a calibrated p is, as `studio eval` and the Results tab print it: Brier score, expected calibration
error, the reliability diagram's points and the risk–coverage curve.

Apart from studio.decision because the robot never needs them: they judge a tuning run's p on labelled images;
the decision rule itself stays in the ground floor, one rule for tuning and the runtime.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

ECE_BINS = 10


def brier(p: Any, labels: Any) -> float:
    """Mean squared distance of p from the outcome (1 for +1, 0 for −1)."""
    pv, y = np.asarray(p, dtype=np.float64), (np.asarray(labels) > 0).astype(np.float64)
    return float(np.mean((pv - y) ** 2)) if pv.size else math.nan


def _finite(p: Any, labels: Any) -> tuple[np.ndarray, np.ndarray]:
    """p and its outcomes (1 for +1, 0 otherwise) where p is a number: NaN p (no decision possible) is no
    probability, so it is in no bin and in no denominator."""
    pv, y = np.asarray(p, dtype=np.float64), (np.asarray(labels) > 0).astype(np.float64)
    ok = np.isfinite(pv)
    return pv[ok], y[ok]


def ece(p: Any, labels: Any, bins: int = ECE_BINS) -> float:
    """Expected calibration error: over equal-width bins of p (p = 1.0 in the last), the count-weighted
    |mean p − share positive|, over the images with a finite p (NaN when there is none)."""
    pv, y = _finite(p, labels)
    if not pv.size:
        return math.nan
    idx = np.minimum((pv * bins).astype(np.int64), bins - 1)
    total = 0.0
    for b in range(bins):
        sel = idx == b
        if sel.any():
            total += sel.sum() * abs(pv[sel].mean() - y[sel].mean())
    return float(total / pv.size)


def reliability(p: Any, labels: Any, bins: int = ECE_BINS) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(mean p, share positive, count) per non-empty equal-width bin: the points of a reliability diagram."""
    pv, y = _finite(p, labels)
    idx = np.minimum((pv * bins).astype(np.int64), bins - 1)
    keep = [b for b in range(bins) if np.any(idx == b)]
    return (
        np.array([pv[idx == b].mean() for b in keep]),
        np.array([y[idx == b].mean() for b in keep]),
        np.array([np.count_nonzero(idx == b) for b in keep]),
    )


def risk_coverage(p: Any, labels: Any) -> tuple[np.ndarray, np.ndarray]:
    """(coverage, error among the answered) as the band narrows: images answered most confident first."""
    pv, y = np.asarray(p, dtype=np.float64), np.asarray(labels)
    order = np.argsort(-np.abs(pv - 0.5), kind="stable")
    wrong = (np.where(pv > 0.5, 1, -1) != y)[order]
    k = np.arange(1, pv.size + 1)
    return k / max(pv.size, 1), np.cumsum(wrong) / k


def hard_p(labels: Any) -> np.ndarray:
    """The bare verdict read as a probability (1 for +1, 0 for −1, 0.5 unsure): 'before calibration'."""
    lab = np.asarray(labels)
    return np.where(lab > 0, 1.0, np.where(lab < 0, 0.0, 0.5))
