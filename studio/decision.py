"""The one decision rule: from scores to a verdict, a calibrated probability and "unsure", shared by tuning and
the robot so the two can never decide differently.

Everything that predicts imports this module: the objective's accuracy (studio.tuning.objective.Problem.predict), the
k-fold runs and the calibration of studio.tuning.evaluate, export's pruning, the Results tab, and the runtime
(studio.runtime.predict). It needs numpy only, so a robot without the studio's extras can import it.

Rules, named in a recognizer's `decision.rule`:

- schema 1, "itr-mean-dot-direction" / "vqa-weighted-yes-share" (kept exactly for old files): +1 when the score is
  strictly above the threshold, else −1; for VQA a question with no valid answer among the copies has share 0,
  i.e. a vote for the negative state (the paper's a_ij = 0, right for E but a lean at run time).
- schema 2, "itr-mean-dot-direction-v2" / "vqa-valid-yes-share-v2": a VQA question with no valid answer has no
  vote (the weighted share is renormalised over the questions that do); an image with no valid answer at all
  sits exactly on the threshold. A score exactly on the threshold (a tie, common in VQA where shares are
  multiples of 1/N_rand) is "unsure" in every recognizer that carries an abstention band — which every tuned
  export does. ALL exported from the templates alone has none: it never abstains and a tie goes to −1, as the
  paper's bool(a_w > 0.5).

Calibration is temperature-only: p = σ(a · margin) with a ≥ 0, fitted on out-of-fold margins by Firth's
penalised maximum likelihood. Why one parameter: with 20 images a bias term is poorly determined and, worse, would
let p > 0.5 disagree with the verdict's sign; with p(0) = 0.5 the probability and the label always agree and the
abstention band is a symmetric margin band. Why Firth: 20 out-of-fold margins are often perfectly separated,
where plain maximum likelihood sends the slope to infinity and calls every verdict certain; Firth's penalty keeps
it finite and nearly unbiased where the classes overlap (Platt's smoothed targets, tried first, shrank p towards
0.5 by a third on the planted two-Gaussian test). Where the margins separate the labels, the slope stays modest:
p is under- rather than over-confident, which is the safe side for a robot. a = 0 (margins that carry no
information, or point the wrong way) gives p = 0.5 everywhere, so every verdict is unsure rather than wrong.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

RULES_V1 = {"itr": "itr-mean-dot-direction", "vqa": "vqa-weighted-yes-share"}
RULES_V2 = {"itr": "itr-mean-dot-direction-v2", "vqa": "vqa-valid-yes-share-v2"}
THRESHOLDS = {"itr": 0.0, "vqa": 0.5}
CALIBRATION_METHOD = "temperature"
#: slope and offset (ONE, ALL): chosen over temperature only where it predicts the out-of-fold labels better
OFFSET_METHOD = "slope-offset"
CALIBRATION_METHODS = (CALIBRATION_METHOD, OFFSET_METHOD)
TARGET_ERROR = 0.05
#: the confidence of the band's promise (choose_band): at most 1 recognizer in 10 is promised met and errs more
BAND_CONFIDENCE = 0.9


class DecisionError(ValueError):
    """Inputs the decision rule cannot use (an unknown rule, shapes that do not match)."""


def rule_kind(rule: str) -> tuple[str, int]:
    """('itr' | 'vqa', 1 | 2) of a rule name; DecisionError for a name no studio wrote."""
    for version, rules in ((1, RULES_V1), (2, RULES_V2)):
        for kind, name in rules.items():
            if name == rule:
                return kind, version
    raise DecisionError(
        f"unknown decision rule {rule!r}; known: {', '.join([*RULES_V1.values(), *RULES_V2.values()])}"
    )


# --- scores --------------------------------------------------------------------------------------------------


def shares_and_valid(
    parsed: Sequence[Sequence[str]], polarities: Sequence[int]
) -> tuple[np.ndarray, np.ndarray]:
    """One image's parsed answers [copy][question] → (share y_i of valid answers implying +1, valid_i).

    "yes" implies the question's polarity p_i and "no" implies −p_i; "invalid" answers are left out; any other
    answer is refused (DecisionError). A question with no valid answer gets y_i = 0 and valid_i = False.
    """
    pol = np.asarray(polarities)
    n_q = pol.shape[0]
    pos = np.zeros(n_q)
    n_valid = np.zeros(n_q)
    for answers in parsed:
        if len(answers) != n_q:
            raise DecisionError(f"got {len(answers)} answers for {n_q} questions")
        for i, a in enumerate(answers):
            if a == "invalid":
                continue
            if a not in ("yes", "no"):  # a parser's slip must not become a silent vote for −p_i
                raise DecisionError(f"answer {a!r} to question {i} is not 'yes', 'no' or 'invalid'")
            n_valid[i] += 1
            implied = pol[i] if a == "yes" else -pol[i]
            pos[i] += implied == 1
    shares = np.divide(pos, n_valid, out=np.zeros(n_q), where=n_valid > 0)
    return shares, n_valid > 0


def vqa_scores(shares: Any, valid: Any, weights: Any, rule: str) -> np.ndarray:
    """(N, N_Q) shares and valid mask, (N_Q,) or (P, N_Q) weights → (N,) or (P, N) weighted yes shares.

    Schema 1: Σ w_i y_i / Σ w_i with y_i = 0 where invalid. Schema 2: Σ w_i y_i v_i / Σ w_i v_i, and exactly the
    threshold 0.5 where no weighted question has a valid answer (no evidence either way: a tie).
    NaN where the weights sum to 0 (no decision at all).
    """
    s = np.where(np.asarray(valid, dtype=bool), np.asarray(shares, dtype=np.float64), 0.0)
    w = np.asarray(weights, dtype=np.float64)
    single = w.ndim == 1
    w2 = w[None, :] if single else w
    if rule_kind(rule)[1] == 1:
        den = np.broadcast_to(w2.sum(axis=1)[:, None], (w2.shape[0], s.shape[0]))
    else:
        den = w2 @ np.asarray(valid, dtype=np.float64).T
    num = w2 @ s.T
    with np.errstate(divide="ignore", invalid="ignore"):
        out = num / np.where(den > 0, den, np.nan)
    if rule_kind(rule)[1] == 2:
        no_vote = (den <= 0) & (w2.sum(axis=1)[:, None] > 0)
        out[no_vote] = THRESHOLDS["vqa"]
    return out[0] if single else out


# --- verdicts ------------------------------------------------------------------------------------------------


def decide_margins(margins: Any, *, ties_unsure: bool) -> np.ndarray:
    """Labels from signed margins (score − threshold): +1 above 0, −1 below; a tie (exactly 0) is 0 ("unsure")
    when ties_unsure, else −1 (the paper's strict >). NaN (no decision possible) is 0 either way."""
    m = np.asarray(margins, dtype=np.float64)
    out = np.where(m > 0, 1, -1).astype(np.int8)
    if ties_unsure:
        out[m == 0] = 0
    out[np.isnan(m)] = 0
    return out


def decide(score: float, threshold: float) -> tuple[int, float]:
    """Schema 1's rule for one score: +1 strictly above the threshold, else −1; the margin is signed."""
    return (1 if score > threshold else -1), float(score - threshold)


@dataclass(frozen=True)
class Calibration:
    """p = σ(slope · margin + offset): the calibrated probability of the positive state (module docstring).

    method "temperature": offset 0, so p > 0.5 exactly when the margin is. "slope-offset" (ONE and ALL, whose
    threshold nobody tuned): the offset moves where p crosses one half, and the verdict follows p (verdicts).
    """

    slope: float
    n: int = 0
    method: str = CALIBRATION_METHOD
    offset: float = 0.0

    def logit(self, margins: Any) -> np.ndarray:
        return self.slope * np.asarray(margins, dtype=np.float64) + self.offset

    def p(self, margins: Any) -> np.ndarray:
        return 0.5 * (1.0 + np.tanh(0.5 * self.logit(margins)))  # σ(z) without overflow

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {"method": self.method, "slope": float(self.slope), "n": int(self.n)}
        if self.method == OFFSET_METHOD:
            out["offset"] = float(self.offset)
        return out

    @classmethod
    def from_json(cls, block: Mapping[str, Any]) -> Calibration:
        return cls(
            slope=float(block["slope"]),
            n=int(block.get("n", 0)),
            method=str(block["method"]),
            offset=float(block.get("offset", 0.0)),
        )


@dataclass(frozen=True)
class Abstain:
    """The abstention band: a verdict with |p − 0.5| ≤ half_width is "unsure" (half_width 0: ties only).

    met: the band's promise holds: `bound`, a `confidence` (90 %) Clopper–Pearson upper bound on the error of the
    out-of-fold images it answers, is at most target_error (see choose_band). met false: the band aims at the
    target (or comes closest) but cannot promise it; `bound` then says what can be promised.
    """

    half_width: float
    target_error: float = TARGET_ERROR
    met: bool = True
    error: float | None = None  # counted error on the answered out-of-fold images at this band
    coverage: float | None = None  # share of out-of-fold images answered
    n: int = 0
    bound: float | None = (
        None  # upper confidence bound on the answered images' error (None: files before schema 4)
    )
    confidence: float | None = None  # of that bound

    def unsure(self, p: Any) -> np.ndarray:
        return np.abs(np.asarray(p, dtype=np.float64) - 0.5) <= self.half_width

    def unsure_top(self, p_top: Any) -> np.ndarray:
        """K states: unsure where the top probability − ½ is within the band (K = 2: the same as `unsure`)."""
        return np.asarray(p_top, dtype=np.float64) - 0.5 <= self.half_width

    @property
    def answered(self) -> int:
        """How many out-of-fold images the band answers."""
        return int(round((self.coverage or 0.0) * self.n))

    def to_json(self) -> dict[str, Any]:
        return {
            "half_width": float(self.half_width),
            "target_error": float(self.target_error),
            "met": bool(self.met),
            "error": None if self.error is None else float(self.error),
            "coverage": None if self.coverage is None else float(self.coverage),
            "n": int(self.n),
            "bound": None if self.bound is None else float(self.bound),
            "confidence": None if self.confidence is None else float(self.confidence),
        }

    @classmethod
    def from_json(cls, block: Mapping[str, Any]) -> Abstain:
        return cls(
            half_width=float(block["half_width"]),
            target_error=float(block["target_error"]),
            met=bool(block["met"]),
            error=block.get("error"),
            coverage=block.get("coverage"),
            n=int(block.get("n", 0)),
            bound=block.get("bound"),
            confidence=block.get("confidence"),
        )


#: the band of a tuned recognizer that could not be calibrated: ties are unsure, nothing else is
TIES_ONLY = Abstain(half_width=0.0, met=False)


def verdicts(
    margins: Any, calibration: Calibration | None, abstain: Abstain | None
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """(labels ±1 or 0 when unsure, p or None, unsure) for margins: THE runtime decision of a recognizer.

    The label is the side of p (of the margin where the calibration has no offset, the same thing). No abstention band (ALL from the templates alone, schema-1 files): never unsure, a tie is −1. With one: a tie
    is unsure, and so is any verdict whose calibrated p lies within the band.
    """
    m = np.asarray(margins, dtype=np.float64)
    # the verdict follows p: with an offset p crosses one half where slope · m + offset does, not at m = 0
    shifted = calibration is not None and calibration.offset != 0.0
    labels = decide_margins(calibration.logit(m) if shifted else m, ties_unsure=abstain is not None)
    p = None if calibration is None else calibration.p(m)
    if abstain is None:
        unsure = np.isnan(m)
    else:
        unsure = (labels == 0) | (np.zeros(m.shape, bool) if p is None else abstain.unsure(p))
    labels = np.where(unsure, 0, labels).astype(np.int8)
    return labels, p, unsure


def verdict_of_score(
    score: float, threshold: float, calibration: Calibration | None, abstain: Abstain | None
) -> tuple[float, int, float | None, bool]:
    """One binary score → (margin, label, p, unsure), exactly as a loaded recognizer decides one image.

    studio.runtime's Recognizer.decide and `studio eval`'s verdicts of the exported recognizer both call this, so
    the p that eval reports for an image is the p the robot computes, to the bit (the same float operations)."""
    margin = float(score) - threshold
    labels, p, unsure = verdicts(np.array([margin]), calibration, abstain)
    return margin, int(labels[0]), None if p is None else float(p[0]), bool(unsure[0])


# --- fitting -------------------------------------------------------------------------------------------------


def fit_calibration(margins: Sequence[float] | np.ndarray, labels: Sequence[int] | np.ndarray) -> Calibration:
    """Temperature-only calibration p = σ(a · m), a ≥ 0, on (out-of-fold) margins and their true ±1 labels.

    Firth's penalised likelihood (the Jeffreys prior, ½ log I(a)): it removes most of maximum likelihood's small-
    sample bias and stays finite when the margins separate the labels perfectly. The score equation
    Σ_j (t_j − σ_j) m_j + ½ Σ_j σ_j(1 − σ_j)(1 − 2σ_j) m_j³ / I(a) = 0 is solved by bisection on [0, ∞).
    """
    m = np.asarray(margins, dtype=np.float64)
    y = np.asarray(labels)
    if m.shape != y.shape or m.ndim != 1:
        raise DecisionError(f"need one label per margin, got {m.shape} margins and {y.shape} labels")
    ok = np.isfinite(m)
    m, t = m[ok], (y[ok] > 0).astype(np.float64)
    n = int(m.size)
    if n == 0 or not np.any(m != 0):
        return Calibration(slope=0.0, n=n)
    m2, m3 = m * m, m * m * m

    def score(a: float) -> float:
        p = 0.5 * (1.0 + np.tanh(0.5 * a * m))
        w = p * (1.0 - p)
        info = float(np.dot(w, m2))
        firth = 0.5 * float(np.dot(w * (1.0 - 2.0 * p), m3)) / info if info > 0 else 0.0
        return float(np.dot(t - p, m)) + firth

    if score(0.0) <= 0:  # the margins do not point towards the labels: they carry no information
        return Calibration(slope=0.0, n=n)
    lo, hi = 0.0, 1.0 / float(np.max(np.abs(m)))
    while score(hi) > 0 and hi < 1e12 / float(np.max(np.abs(m))):
        lo, hi = hi, hi * 2.0
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        if score(mid) > 0:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-12 * hi:
            break
    return Calibration(slope=0.5 * (lo + hi), n=n)


def _binomial_cdf(errors: int, n: int, u: float) -> float:
    """P(Bin(n, u) ≤ errors), summed in log space (n is a few hundred out-of-fold images at most)."""
    if u <= 0.0:
        return 1.0
    if u >= 1.0:
        return 0.0 if errors < n else 1.0
    lu, l1u = math.log(u), math.log1p(-u)
    log_n = math.lgamma(n + 1)
    return float(
        sum(
            math.exp(log_n - math.lgamma(i + 1) - math.lgamma(n - i + 1) + i * lu + (n - i) * l1u)
            for i in range(errors + 1)
        )
    )


def error_upper_bound(errors: int, answered: int, confidence: float = BAND_CONFIDENCE) -> float:
    """The one-sided Clopper–Pearson upper bound on an error rate seen as `errors` in `answered` images: the u
    with P(Bin(answered, u) ≤ errors) = 1 − confidence (1.0 when nothing is answered). For no errors it is
    1 − (1 − confidence)^(1/answered): 10.9 % for 20 images at 90 %, 5 % only from 45 images on."""
    if answered <= 0 or errors >= answered:
        return 1.0
    alpha = 1.0 - confidence
    lo, hi = errors / answered, 1.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if _binomial_cdf(errors, answered, mid) > alpha:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-12:
            break
    return hi


def answers_to_promise(target_error: float = TARGET_ERROR, confidence: float = BAND_CONFIDENCE) -> int | None:
    """The fewest answered images, all right, whose error bound is within the target (45 for 5 % at 90 %);
    None for a target of 0, which no count can promise."""
    if target_error <= 0:
        return None
    return math.ceil(math.log(1.0 - confidence) / math.log1p(-target_error) - 1e-9)


def _sigmoid(z: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * z))


def fit_calibration_offset(
    margins: Sequence[float] | np.ndarray, labels: Sequence[int] | np.ndarray
) -> Calibration | None:
    """p = σ(a · m + b) by Firth's penalised likelihood (finite on separated margins, as fit_calibration), by Newton
    steps with step halving; None where it cannot help: fewer than 3 margins, margins all equal, or a slope ≤ 0
    (margins pointing the wrong way carry no information, and temperature then gives p = 0.5)."""
    m = np.asarray(margins, dtype=np.float64)
    y = np.asarray(labels)
    if m.shape != y.shape or m.ndim != 1:
        raise DecisionError(f"need one label per margin, got {m.shape} margins and {y.shape} labels")
    ok = np.isfinite(m)
    m, t = m[ok], (y[ok] > 0).astype(np.float64)
    if m.size < 3 or np.ptp(m) == 0:
        return None
    x = np.column_stack([m, np.ones(m.size)])

    def penalised(beta: np.ndarray) -> tuple[float, np.ndarray, np.ndarray] | None:
        p = np.clip(_sigmoid(x @ beta), 1e-300, 1 - 1e-16)
        w = p * (1 - p)
        info = x.T @ (w[:, None] * x)
        sign, logdet = np.linalg.slogdet(info)
        if sign <= 0:
            return None
        ll = float(np.sum(t * np.log(p) + (1 - t) * np.log1p(-p))) + 0.5 * logdet
        return ll, p, info

    beta = np.zeros(2)
    state = penalised(beta)
    if state is None:
        return None
    for _ in range(200):
        ll, p, info = state
        inv = np.linalg.inv(info)
        w = p * (1 - p)
        hat = w * np.einsum("ij,jk,ik->i", x, inv, x)
        step = inv @ (x.T @ (t - p + hat * (0.5 - p)))
        for _ in range(40):  # halve the step until the penalised likelihood does not fall
            trial = penalised(beta + step)
            if trial is not None and trial[0] >= ll - 1e-12:
                break
            step = step / 2
        else:
            break
        beta, state = beta + step, trial
        if np.max(np.abs(step)) <= 1e-10 * (1 + np.max(np.abs(beta))):
            break
    if not beta[0] > 0 or not np.all(np.isfinite(beta)):
        return None
    return Calibration(slope=float(beta[0]), n=int(m.size), method=OFFSET_METHOD, offset=float(beta[1]))


def log_loss(p: Any, labels: Any) -> float:
    """Mean −log of the probability given to the outcome (p clipped to [1e−12, 1 − 1e−12])."""
    pv = np.clip(np.asarray(p, dtype=np.float64), 1e-12, 1 - 1e-12)
    y = np.asarray(labels) > 0
    return float(-np.mean(np.where(y, np.log(pv), np.log1p(-pv)))) if pv.size else math.nan


def choose_calibration(
    margins: Sequence[float] | np.ndarray, labels: Sequence[int] | np.ndarray, *, offset: bool
) -> Calibration:
    """Temperature, or (offset=True: ONE and ALL, whose threshold was not tuned) slope + offset where it predicts
    the labels better: by leave-one-out log loss over the (out-of-fold) margins, each held-out margin predicted by
    both calibrations fitted without it. A tie keeps temperature, the simpler one, with p(0) = 0.5.

    Why: margins that a threshold separates but that all sit above 0 (a prompt set biased towards one state) give
    temperature a large slope and a band that answers almost nothing, never the negative state; the offset moves
    p's one half to where the states part (tests/test_decision.py plants it)."""
    temperature = fit_calibration(margins, labels)
    if not offset:
        return temperature
    both = fit_calibration_offset(margins, labels)
    if both is None:
        return temperature
    m = np.asarray(margins, dtype=np.float64)
    y = np.asarray(labels)
    keep = np.flatnonzero(np.isfinite(m))
    loss_t, loss_o = [], []
    for j in keep:
        rest = keep[keep != j]
        t_j = fit_calibration(m[rest], y[rest])
        o_j = fit_calibration_offset(m[rest], y[rest]) or t_j
        loss_t.append(log_loss(t_j.p(m[j : j + 1]), y[j : j + 1]))
        loss_o.append(log_loss(o_j.p(m[j : j + 1]), y[j : j + 1]))
    return both if np.mean(loss_o) < np.mean(loss_t) else temperature


def choose_band(
    p: Sequence[float] | np.ndarray,
    labels: Sequence[int] | np.ndarray,
    target_error: float = TARGET_ERROR,
    confidence: float = BAND_CONFIDENCE,
) -> Abstain:
    """The abstention band, and what it can promise.

    The promise (met = True): the widest-answering band whose answered out-of-fold images' error has a
    Clopper–Pearson upper bound (at `confidence`) within target_error, found by fixed-sequence testing: from the
    band answering the fewest images that could pass (answers_to_promise: 45 for 5 % at 90 %) outwards, one
    image more at a time, stopping at the first that fails. Testing in a fixed order and stopping at the first
    failure keeps the chance that a recognizer is promised "met" while its band errs above the target at most
    1 − confidence however many bands were tried (docs/band.md measures it: 5.4–9.2 % of recognizers in the
    worst planted case over ten seed ranges, target 5 %; conditional on a met card the error can still sit just
    above the target). A promise needs evidence: with fewer than 45 out-of-fold images it cannot
    be made at all, whatever the images say.

    The aim (met = False): otherwise the band is chosen as before schema 4, the narrowest whose answered images
    err at most target_error both as counted and as the calibrated p expects it (mean min(p, 1 − p)), else the
    closest to it (the lowest of the two figures' larger) among bands that answer something. On planted margins
    (docs/band.md) it errs about the target on average over recognizers, but one recognizer in three or more
    errs above it, so its `bound` is what the card can say: the 90 % upper bound for the images it answered.

    Candidates are h = 0 (ties only) and each image's own |p − 0.5| (the band just taking that image in).
    `error` is the counted error on the answered images.
    """
    pv = np.asarray(p, dtype=np.float64)
    y = np.asarray(labels)
    if pv.shape != y.shape or pv.ndim != 1:
        raise DecisionError(f"need one label per probability, got {pv.shape} and {y.shape}")
    conf = np.abs(pv - 0.5)
    wrong = np.where(pv > 0.5, 1, -1) != y
    expected = np.minimum(pv, 1.0 - pv)  # the calibrated p's own chance that its verdict is wrong
    return band_from(conf, wrong, expected, 0.0, target_error, confidence)


def band_from(
    conf: np.ndarray,
    wrong: np.ndarray,
    expected: np.ndarray,
    floor: float,
    target_error: float = TARGET_ERROR,
    confidence: float = BAND_CONFIDENCE,
) -> Abstain:
    """choose_band's rule on any verdicts: `conf` the top probability − ½ (K = 2: |p − ½|), `wrong` whether the
    verdict is wrong, `expected` 1 − the top probability, `floor` the narrowest band (K = 2: 0, ties only; K > 2:
    −½, nothing but ties unsure, as a top probability can lie below ½). One rule, so K states promise what two do."""
    n = conf.size
    candidates = np.unique(np.concatenate([[floor], conf]))
    counts = [
        (int(np.count_nonzero(conf > h)), int(np.count_nonzero(wrong & (conf > h)))) for h in candidates
    ]

    def band(i: int, met: bool) -> Abstain:
        k, e = counts[i]
        bound = error_upper_bound(e, k, confidence)
        return Abstain(
            float(candidates[i]), float(target_error), met, e / k, k / n, n, bound, float(confidence)
        )

    need = answers_to_promise(target_error, confidence)
    promised = None
    for i in range(len(candidates) - 1, -1, -1):  # fewest answered first
        k, e = counts[i]
        if need is None or k < need:
            continue
        if error_upper_bound(e, k, confidence) > target_error:
            break
        promised = i
    if promised is not None:
        return band(promised, True)
    best: tuple[float, int] | None = None  # (larger error figure, candidate)
    for i, h in enumerate(candidates):
        k, e = counts[i]
        if k == 0:
            continue
        worse = max(e / k, float(np.mean(expected[conf > h])))
        if worse <= target_error:
            return band(i, False)
        if best is None or worse < best[0]:
            best = (worse, i)
    if best is None:  # nothing can be answered (every p is 0.5)
        return Abstain(float(floor), float(target_error), False, None, 0.0, n, 1.0, float(confidence))
    return band(best[1], False)


def labels_to_promise(abstain: Abstain) -> int | None:
    """About how many more labelled images per state would let a band like this one keep its promise: enough
    out-of-fold images that, at its coverage, it answers answers_to_promise() of them (None: it answers none)."""
    need = answers_to_promise(abstain.target_error, abstain.confidence or BAND_CONFIDENCE)
    if need is None or not abstain.coverage:
        return None
    total = math.ceil(need / abstain.coverage - 1e-9)
    return max(0, math.ceil((total - abstain.n) / 2))


def describe_band(abstain: Abstain) -> str:
    """What the band promises, in the words the card, `studio eval` and the Results tab use (docs/band.md has the
    figures behind them). One sentence, no trailing full stop."""
    t = f"{100 * abstain.target_error:g} %"
    conf = f"{100 * (abstain.confidence or BAND_CONFIDENCE):g} %"
    k, n = abstain.answered, abstain.n
    bound = "" if abstain.bound is None else f"{100 * abstain.bound:.1f} %"
    if abstain.coverage is None:
        return "not calibrated: only ties are unsure and nothing is promised"
    if k == 0:
        return f"the band answers none of the {n} out-of-fold images: it can promise nothing"
    seen = f"{k} of {n} out-of-fold images answered, {100 * (abstain.error or 0.0):.0f} % of them wrong"
    if abstain.bound is None:  # written before schema 4: no bound recorded
        return f"{seen}; no error bound recorded (exported before schema 4): the target {t} is not a promise"
    if abstain.met:
        return (
            f"promise met: the answered images err at most {bound} ({conf} upper bound, {seen}); of all "
            f"recognizers at most 1 in 10 gets this promise and errs above the target (docs/band.md)"
        )
    aims = "aims at" if (abstain.error or 0.0) <= abstain.target_error else "comes closest to"
    more = labels_to_promise(abstain)
    need = answers_to_promise(abstain.target_error, abstain.confidence or BAND_CONFIDENCE)
    lift = (
        ""
        if more is None or need is None
        else f"; a {t} promise needs {need} answered images without an error, about {more} more labels per state"
        f" at this coverage"
    )
    return (
        f"promise not met: the band {aims} {t} error but can promise only {bound} ({conf} upper bound, {seen}); "
        f"on a fair planted problem 4 such recognizers in 10 err above the target (docs/band.md){lift}"
    )


# --- how good the probabilities are --------------------------------------------------------------------------
