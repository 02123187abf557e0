"""The paper's evaluation protocol: OPT / ONE / ALL on D_opt and D_eval, plus what the paper could not report.

The paper tuned and scored OPT on the same 20 images (D_opt) and had no validation data; here OPT's accuracy on
D_opt is also estimated by stratified k-fold cross-validation, re-running the whole GA on each training fold, so a
weight vector never sees the images it is scored on. Beside it stands the strongest simple few-shot baseline for
ITR: L2-regularised logistic regression on the image embeddings, on the same folds.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from studio import decision as dec
from studio.tuning import metrics
from studio.tuning.evaluate_k import calibrate_setting_k, confusion, confusion_lines
from studio.tuning.ga import ONE_MEANS, GASettings, all_weights, one_weights, optimise_many
from studio.tuning.objective import Problem

SETTINGS = ("opt", "one", "all")
#: the settings whose threshold was not tuned: calibrated with an offset where it helps (calibrate_setting)
OFFSET_SETTINGS = ("one", "all")
DEFAULT_FOLDS = 5
RANDOM_WEIGHTS_BANNER = (
    "NOTE: this model has RANDOM weights (a tiny test model). Its scores, fitness and accuracies mean nothing; "
    "they only show that the pipeline runs."
)


# ---- folds and baselines ---------------------------------------------------------------------------------------


def stratified_folds(labels: Sequence[int] | np.ndarray, k: int, seed: int = 0) -> list[np.ndarray]:
    """k test folds (index arrays), each with its share of both labels; every image is in exactly one.

    k is lowered to the size of the smaller class when that is smaller, so every training fold holds both
    states. Raises ValueError when a class has fewer than 2 images (no fold could train on it and test on it).
    """
    labels = np.asarray(labels)
    binary = bool(np.all(np.isin(labels, (1, -1))))
    classes = (1, -1) if binary else tuple(range(int(labels.max()) + 1))  # K states: indices 0 … K − 1
    counts = {c: int(np.count_nonzero(labels == c)) for c in classes}
    smallest = min(counts.values())
    if smallest < 2:
        has = (
            f"{counts[1]} positive and {counts[-1]} negative"
            if binary
            else ", ".join(f"{n} of state {c}" for c, n in counts.items())
        )
        raise ValueError(f"cross-validation needs at least 2 images of each state in D_opt; it has {has}")
    if k < 2:
        raise ValueError(f"cross-validation needs k ≥ 2 folds, got {k}")
    k = min(k, smallest)
    rng = np.random.default_rng(seed)
    fold_of = np.empty(labels.size, dtype=np.int64)
    offset = 0
    for c in classes:
        idx = rng.permutation(np.flatnonzero(labels == c))
        fold_of[idx] = (np.arange(idx.size) + offset) % k
        offset += idx.size  # continue the rotation so fold sizes stay even across both classes
    return [np.flatnonzero(fold_of == f) for f in range(k)]


def _train_rows(n: int, test: np.ndarray) -> np.ndarray:
    mask = np.ones(n, dtype=bool)
    mask[test] = False
    return np.flatnonzero(mask)


def logreg_predict(
    train_embeddings: np.ndarray, train_labels: np.ndarray, test_embeddings: np.ndarray, c: float = 1.0
) -> np.ndarray:
    """L2 logistic regression on image embeddings (N, N_rand, d): trained on every RGB-shifted copy, an image
    predicted from the mean decision value over its copies — the same use of the copies as ITR's mean cosine.

    Features are standardised on the training copies first (the usual linear probe): unit-norm embeddings have
    tiny coordinates, which would let the L2 penalty alone decide the fit.
    """
    from sklearn.linear_model import LogisticRegression
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    n, r, d = train_embeddings.shape
    x = train_embeddings.reshape(n * r, d)
    y = np.repeat(np.asarray(train_labels), r)
    model = make_pipeline(StandardScaler(), LogisticRegression(C=c, max_iter=2000))
    model.fit(x, y)
    m, r2, _ = test_embeddings.shape
    score = model.decision_function(test_embeddings.reshape(m * r2, d)).reshape(m, r2).mean(axis=1)
    positive = model.classes_[1]  # decision_function > 0 means classes_[1]
    return np.where(score > 0, positive, -positive)


# ---- one project, one model ------------------------------------------------------------------------------------


@dataclass
class Evaluation:
    """The paper's table for one project and one model, with cross-validation and the baseline."""

    project: str
    model_spec: str
    kind: str
    random_weights: bool
    n_prompts: int
    n_opt: int
    n_eval: int
    accuracy: dict[str, dict[str, float | None]]  # setting → "opt" / "eval" → share right
    objective: dict[str, dict[str, float | None]]  # setting → split → E
    kfold: dict[str, float | None]  # "opt", "one", "all", "logreg" → k-fold accuracy on D_opt
    k: int | None  # folds used (None: not possible, see kfold_note)
    kfold_note: str = ""
    logreg: dict[str, float | None] | None = None  # ITR: trained on D_opt → accuracy on "opt" and "eval"
    prompts_used: dict[str, int] = field(default_factory=dict)  # setting → prompts with weight > 0
    engine: str = "fast"
    seed: int = 0
    ga: dict[str, Any] = field(default_factory=dict)
    #: setting → split → the paper's own count (a^j_w > 0.5, b^j_w > 0) / N: compares with the paper's table
    paper_accuracy: dict[str, dict[str, float | None]] = field(default_factory=dict)
    #: setting → SettingCalibration.to_json(): the calibration and band from the k-fold runs, scored on D_eval
    calibration: dict[str, dict[str, Any]] = field(default_factory=dict)
    #: the state names in order (K ≥ 2) and setting → split → the (K, K + 1) confusion matrix (evaluate_k)
    states: list[str] = field(default_factory=list)
    confusion: dict[str, dict[str, list[list[int]] | None]] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def _acc(problem: Problem | None, w: np.ndarray) -> float | None:
    return None if problem is None else float(problem.accuracy(w))


def _obj(problem: Problem | None, w: np.ndarray) -> float | None:
    if problem is None:
        return None
    e = float(problem.fitness(np.asarray(w)[None])[0])
    return e if np.isfinite(e) else None


def cross_validate(
    problem: Problem,
    folds: Sequence[np.ndarray],
    *,
    settings: GASettings,
    engine: str = "fast",
    seed: int = 0,
    embeddings: np.ndarray | None = None,
    oof_margins: dict[str, np.ndarray] | None = None,
    oof_scores: dict[str, np.ndarray] | None = None,
) -> dict[str, float | None]:
    """k-fold accuracy on `problem` of OPT (the GA re-run on each training fold), ONE (chosen on the training
    fold), ALL, and — given embeddings — logistic regression. Only training rows ever shape the weights.

    Given a dict, `oof_margins` receives setting → (N,) out-of-fold margins, in `problem`'s row order: each image's
    margin under weights tuned without it (what calibration and the abstention band are fitted on). K states:
    `oof_scores` receives setting → (N, K) out-of-fold state scores, what the softmax calibration is fitted on."""
    right = {name: 0 for name in ("opt", "one", "all", "logreg")}
    margins = {name: np.full(problem.n_images, np.nan) for name in SETTINGS}
    scores = {name: np.full((problem.n_images, problem.n_states), np.nan) for name in SETTINGS}
    trains = [problem.subset(_train_rows(problem.n_images, test)) for test in folds]
    # the fold runs advance together (the fast engine batches problems of one shape); each is the run it would be
    # alone with its seed, so the result does not depend on this
    runs = optimise_many(trains, engine, settings, seeds=[seed + f for f in range(len(folds))])
    for f, test in enumerate(folds):
        train = trains[f]
        held = problem.subset(test)
        w_opt = runs[f].best_weights
        for name, w in (("opt", w_opt), ("one", one_weights(train)), ("all", all_weights(train))):
            right[name] += int(np.count_nonzero(held.predict(w)[0] == held.labels))
            margins[name][test] = held.margins(w)[0]
            if oof_scores is not None:
                scores[name][test] = held.state_scores(w)[0]
        if embeddings is not None:
            train_rows = _train_rows(problem.n_images, test)
            pred = logreg_predict(embeddings[train_rows], problem.labels[train_rows], embeddings[test])
            right["logreg"] += int(np.count_nonzero(pred == problem.labels[test]))
    if oof_margins is not None:
        oof_margins.update(margins)
    if oof_scores is not None:
        oof_scores.update(scores)
    n = problem.n_images
    out: dict[str, float | None] = {name: right[name] / n for name in ("opt", "one", "all")}
    out["logreg"] = right["logreg"] / n if embeddings is not None else None
    return out


@dataclass
class SettingCalibration:
    """One setting's calibration and band (fitted on D_opt's out-of-fold margins) and how they do on D_eval."""

    calibration: dec.Calibration | None
    abstain: dec.Abstain
    oof_p: np.ndarray  # calibrated out-of-fold p on D_opt, row order
    oof_labels: np.ndarray
    eval_p: np.ndarray | None = None  # calibrated p of the full run's weights on D_eval
    eval_labels: np.ndarray | None = None
    eval_metrics: dict[str, float | None] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {
            "calibration": None if self.calibration is None else self.calibration.to_json(),
            "abstain": self.abstain.to_json(),
            "oof": {"p": self.oof_p.tolist(), "labels": self.oof_labels.tolist()},
            "eval": {
                "p": None if self.eval_p is None else self.eval_p.tolist(),
                "labels": None if self.eval_labels is None else self.eval_labels.tolist(),
                **self.eval_metrics,
            },
        }


def calibrate_setting(
    opt: Problem,
    eval_: Problem | None,
    weights: np.ndarray,
    oof_margins: np.ndarray,
    *,
    target_error: float = dec.TARGET_ERROR,
    with_offset: bool = False,
) -> SettingCalibration:
    """Fit the calibration and the abstention band on the out-of-fold margins, then score the full run's `weights`
    on D_eval: Brier and ECE of the bare verdict (p 0 or 1) and of calibrated p, coverage and accuracy answered.

    with_offset (ONE and ALL, whose threshold was not tuned; OPT's GA puts it at 0): slope + offset where it
    predicts the out-of-fold labels better than temperature alone (studio.decision.choose_calibration)."""
    cal = dec.choose_calibration(oof_margins, opt.labels, offset=with_offset)
    oof_p = cal.p(oof_margins)
    band = dec.choose_band(np.where(np.isfinite(oof_p), oof_p, 0.5), opt.labels, target_error)
    out = SettingCalibration(cal, band, oof_p, np.asarray(opt.labels, dtype=np.int64))
    if eval_ is not None:
        m = eval_.margins(weights)[0]
        labels, p, unsure = dec.verdicts(m, cal, band)
        out.eval_p, out.eval_labels = p, np.asarray(eval_.labels, dtype=np.int64)
        out.eval_metrics = eval_metrics(eval_.predict(weights)[0], labels, p, unsure, eval_.labels)
    return out


def eval_metrics(
    bare: np.ndarray, labels: np.ndarray, p: np.ndarray, unsure: np.ndarray, y: np.ndarray
) -> dict[str, float | None]:
    """D_eval's calibration figures from the bare verdicts (±1, 0 on a tie), the verdicts after the band, p and
    the unsure mask: Brier and ECE before (the bare verdict as p 0 or 1) and after, coverage, accuracy answered."""
    answered = ~unsure
    return {
        "brier_before": metrics.brier(metrics.hard_p(bare), y),
        "brier_after": metrics.brier(p, y),
        "ece_before": metrics.ece(metrics.hard_p(bare), y),
        "ece_after": metrics.ece(p, y),
        "coverage": float(np.mean(answered)),
        "accuracy_answered": float(np.mean(labels[answered] == y[answered])) if answered.any() else None,
        "n": int(np.size(y)),
    }


def calibrate(
    opt: Problem,
    weights: dict[str, np.ndarray],
    *,
    settings: GASettings | None = None,
    engine: str = "fast",
    seed: int = 0,
    k: int = DEFAULT_FOLDS,
    target_error: float = dec.TARGET_ERROR,
    eval_: Problem | None = None,
) -> dict[str, SettingCalibration] | None:
    """Calibration and band of each setting from the same k-fold GA runs `evaluate` makes (same folds, same
    seeds, so export and `studio eval` agree); None where no fold split is possible (a state with < 2 images)."""
    try:
        folds = stratified_folds(opt.labels, k, seed)
    except ValueError:
        return None
    margins: dict[str, np.ndarray] = {}
    scores: dict[str, np.ndarray] | None = {} if opt.n_states > 2 else None
    cross_validate(
        opt,
        folds,
        settings=settings or GASettings(),
        engine=engine,
        seed=seed,
        oof_margins=margins,
        oof_scores=scores,
    )
    if scores is not None:
        return {
            s: calibrate_setting_k(
                opt, eval_, np.asarray(weights[s], dtype=np.float64), scores[s], target_error=target_error
            )
            for s in SETTINGS
        }
    return {
        s: calibrate_setting(
            opt,
            eval_,
            np.asarray(weights[s], dtype=np.float64),
            margins[s],
            target_error=target_error,
            with_offset=s in OFFSET_SETTINGS,
        )
        for s in SETTINGS
    }


def evaluate(
    opt: Problem,
    eval_: Problem | None,
    weights: dict[str, np.ndarray],
    *,
    settings: GASettings | None = None,
    engine: str = "fast",
    seed: int = 0,
    k: int = DEFAULT_FOLDS,
    embeddings_opt: np.ndarray | None = None,
    embeddings_eval: np.ndarray | None = None,
    project: str = "",
    model_spec: str = "",
    random_weights: bool = False,
    states: Sequence[str] | None = None,
    fitted_out: dict[str, Any] | None = None,
) -> Evaluation:
    """Score the three weight settings on D_opt and D_eval, and cross-validate on D_opt.

    `weights` holds "opt", "one" and "all" (from a tuning run); the folds re-tune with `settings` and `engine`.
    Given a dict, `fitted_out` receives setting → SettingCalibration, the objects behind `calibration` (what
    export would fit with the fast engine: studio.tuning.pipeline.evaluate_run hands them to export).
    """
    settings = settings or GASettings()
    missing = [s for s in SETTINGS if s not in weights]
    if missing:
        raise ValueError(f"evaluation needs weights for {', '.join(missing)}")
    for s in SETTINGS:
        if np.shape(weights[s]) != (opt.n_prompts,):
            raise ValueError(
                f"weights[{s!r}] has shape {np.shape(weights[s])}, the problem has {opt.n_prompts} prompts"
            )
    if eval_ is not None and eval_.n_prompts != opt.n_prompts:
        raise ValueError("D_opt and D_eval problems must share their prompts")
    accuracy = {s: {"opt": _acc(opt, weights[s]), "eval": _acc(eval_, weights[s])} for s in SETTINGS}
    objective = {s: {"opt": _obj(opt, weights[s]), "eval": _obj(eval_, weights[s])} for s in SETTINGS}

    itr_baseline = opt.kind == "itr" and embeddings_opt is not None and opt.n_states == 2
    try:
        folds = stratified_folds(opt.labels, k, seed)
    except ValueError as err:
        folds, note = None, str(err)
    else:
        note = (
            "" if len(folds) == k else f"k lowered to {len(folds)}: the smaller state has {len(folds)} images"
        )
    calibration: dict[str, dict[str, Any]] = {}
    if folds is not None:
        margins: dict[str, np.ndarray] = {}
        scores: dict[str, np.ndarray] | None = {} if opt.n_states > 2 else None
        kfold = cross_validate(
            opt,
            folds,
            settings=settings,
            engine=engine,
            seed=seed,
            embeddings=embeddings_opt if itr_baseline else None,
            oof_margins=margins,
            oof_scores=scores,
        )
        if scores is not None and len(folds) == len(stratified_folds(opt.labels, DEFAULT_FOLDS, seed)):
            fitted = {
                s: calibrate_setting_k(opt, eval_, np.asarray(weights[s], dtype=np.float64), scores[s])
                for s in SETTINGS
            }
        elif len(folds) == len(stratified_folds(opt.labels, DEFAULT_FOLDS, seed)):
            fitted = {
                s: calibrate_setting(
                    opt,
                    eval_,
                    np.asarray(weights[s], dtype=np.float64),
                    margins[s],
                    with_offset=s in OFFSET_SETTINGS,
                )
                for s in SETTINGS
            }
        else:  # export always calibrates on its own k = DEFAULT_FOLDS runs: show that one, not this k's
            fitted = calibrate(opt, weights, settings=settings, engine=engine, seed=seed, eval_=eval_) or {}
        calibration = {s: c.to_json() for s, c in fitted.items()}
        if fitted_out is not None:
            fitted_out.update(fitted)
    else:
        kfold = {"opt": None, "one": None, "all": None, "logreg": None}
    paper = {
        s: {
            "opt": opt.paper_accuracy(weights[s]),
            "eval": None if eval_ is None else eval_.paper_accuracy(weights[s]),
        }
        for s in SETTINGS
    }

    logreg = None
    if itr_baseline and len(set(opt.labels.tolist())) == 2:
        logreg = {
            "opt": float(np.mean(logreg_predict(embeddings_opt, opt.labels, embeddings_opt) == opt.labels))
        }
        logreg["eval"] = (
            float(np.mean(logreg_predict(embeddings_opt, opt.labels, embeddings_eval) == eval_.labels))
            if eval_ is not None and embeddings_eval is not None
            else None
        )
    return Evaluation(
        project=project,
        model_spec=model_spec,
        kind=opt.kind,
        random_weights=random_weights,
        n_prompts=opt.n_prompts,
        n_opt=opt.n_images,
        n_eval=0 if eval_ is None else eval_.n_images,
        accuracy=accuracy,
        objective=objective,
        kfold=kfold,
        k=None if folds is None else len(folds),
        kfold_note=note,
        logreg=logreg,
        prompts_used={s: int(np.count_nonzero(np.asarray(weights[s]) > 0)) for s in SETTINGS},
        engine=engine,
        seed=seed,
        ga=settings.to_dict(),
        paper_accuracy=paper,
        calibration=calibration,
        states=list(states or ()),
        confusion={
            s: {
                "opt": confusion(opt, weights[s]),
                "eval": None if eval_ is None else confusion(eval_, weights[s]),
            }
            for s in SETTINGS
        },
    )


def _pct(v: float | None) -> str:
    return "-" if v is None else f"{100 * v:.1f}"


def _e(v: float | None) -> str:
    return "-" if v is None else f"{v:.3f}"


def format_evaluation(ev: Evaluation) -> str:
    """The table for people."""
    lines = []
    if ev.random_weights:
        lines += [RANDOM_WEIGHTS_BANNER, ""]
    lines.append(
        f"{ev.project or 'project'} — {ev.model_spec or 'model'} ({ev.kind.upper()}), {ev.n_prompts} prompts"
    )
    lines.append(f"D_opt {ev.n_opt} images, D_eval {ev.n_eval} images")
    lines.append("")
    head = f"{'accuracy %':<22}{'OPT':>8}{'ONE':>8}{'ALL':>8}"
    has_lr = ev.kind == "itr"
    if has_lr:
        head += f"{'LogReg':>9}"
    lines.append(head)
    lines.append("-" * len(head))
    for split, label in (("opt", "D_opt"), ("eval", "D_eval")):
        row = f"{label:<22}" + "".join(f"{_pct(ev.accuracy[s][split]):>8}" for s in SETTINGS)
        if has_lr:
            row += f"{_pct(None if ev.logreg is None else ev.logreg[split]):>9}"
        lines.append(row)
    cv_label = f"D_opt {ev.k}-fold CV" if ev.k else "D_opt k-fold CV"
    row = f"{cv_label:<22}" + "".join(f"{_pct(ev.kfold[s]):>8}" for s in SETTINGS)
    if has_lr:
        row += f"{_pct(ev.kfold['logreg']):>9}"
    lines.append(row)
    lines.append("")
    lines.append(f"{'objective E':<22}{'OPT':>8}{'ONE':>8}{'ALL':>8}")
    for split, label in (("opt", "D_opt"), ("eval", "D_eval")):
        lines.append(f"{label:<22}" + "".join(f"{_e(ev.objective[s][split]):>8}" for s in SETTINGS))
    lines.append(f"{'prompts used':<22}" + "".join(f"{ev.prompts_used.get(s, 0):>8}" for s in SETTINGS))
    lines.append("")
    lines.append(
        f"OPT: GA weights; ONE: {ONE_MEANS} on D_opt; ALL: equal "
        f"weights. k-fold re-runs the GA ({ev.engine} engine, seed {ev.seed}, population {ev.ga.get('population')}"
        f" × {ev.ga.get('generations')} generations) on each training fold."
    )
    if has_lr:
        lines.append(
            "LogReg: L2 logistic regression (C = 1, standardised features) on the image embeddings, same folds."
        )
    if ev.kfold_note:
        lines.append(f"cross-validation: {ev.kfold_note}")
    lines += format_calibration(ev)
    lines += confusion_lines(ev.confusion, ev.states)
    if ev.random_weights:
        lines += ["", RANDOM_WEIGHTS_BANNER]
    return "\n".join(lines)


def format_calibration(ev: Evaluation) -> list[str]:
    """The calibration block of `studio eval`: on D_eval, Brier and ECE before (the bare verdict as p 0 or 1)
    and after calibration, and the band's coverage with the accuracy on what it answers."""
    if not ev.calibration:
        return [
            "",
            "calibration: none (cross-validation was not possible, so there are no out-of-fold margins)",
        ]
    lines = ["", f"{'calibration on D_eval':<22}{'OPT':>8}{'ONE':>8}{'ALL':>8}"]
    rows = (
        ("Brier, bare verdict", "brier_before", _e),
        ("Brier, calibrated p", "brier_after", _e),
        ("ECE, bare verdict", "ece_before", _e),
        ("ECE, calibrated p", "ece_after", _e),
        ("coverage %", "coverage", _pct),
        ("accuracy answered %", "accuracy_answered", _pct),
    )
    for label, key, fmt in rows:
        lines.append(
            f"{label:<22}" + "".join(f"{fmt(ev.calibration[s]['eval'].get(key)):>8}" for s in SETTINGS)
        )
    target = ev.calibration["opt"]["abstain"]["target_error"]
    lines.append(f"unsure band (chosen on the out-of-fold images, target error {100 * target:g} %):")
    for s in SETTINGS:
        block = ev.calibration[s]["abstain"]
        lines.append(
            f"  {s.upper()} |p−0.5| ≤ {block['half_width']:.3f}: {dec.describe_band(dec.Abstain.from_json(block))}"
        )
    offsets = [s.upper() for s in SETTINGS if (ev.calibration[s].get("calibration") or {}).get("offset")]
    lines.append(
        f"p = σ(a · margin{' + b' if offsets else ''}) fitted on the out-of-fold margins of export's "
        f"{DEFAULT_FOLDS}-fold runs (what `studio export` writes, whatever --folds says)"
        + (f"; with an offset b for {', '.join(offsets)}" if offsets else "")
        + ". A promise is a 90 % upper bound on the answered images' error; with fewer than 45 out-of-fold images "
        "none can be made (docs/band.md)."
    )
    return lines
