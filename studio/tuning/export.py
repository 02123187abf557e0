"""Freezing a tuning run into a recognizer: the setting's weights, VQA pruning checked on D_opt, the card's
accuracy measured again on what is exported, and the calibration `studio eval` reports.

The tuning modules (runs, scores, objective, evaluate, models) are imported inside the functions, so importing
studio.recognizer stays light for the robot's runtime.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from studio import decision as dec
from studio.augment import SHIFT_FIRST
from studio.recognizer.format import SETTINGS, RecognizerError
from studio.tuning.freeze import build, model_card, prompt_dict

#: Export leaves out VQA questions weighted below this when that changes nothing on D_opt (see prune_questions).
PRUNE_BELOW = 0.1
PRUNE_TOLERANCE = 1e-3


@dataclass
class Pruning:
    """Which questions export left out and why it was safe: the record that goes into the recognizer."""

    keep: list[int]  # indices of the questions kept, in the original order
    pruned: list[int]
    e_before: float
    e_after: float
    below: float
    tolerance: float

    def record(self, prompts: Sequence[Any], weights: Sequence[float]) -> dict[str, Any]:
        return {
            "below": float(self.below),
            "tolerance": float(self.tolerance),
            "pruned": [prompt_dict(prompts[i], weights[i]) for i in self.pruned],
            "e_before": float(self.e_before),
            "e_after": float(self.e_after),
        }


def prune_questions(
    problem: Any, weights: Sequence[float], *, below: float = PRUNE_BELOW, tolerance: float = PRUNE_TOLERANCE
) -> Pruning:
    """Leave out low-weight VQA questions that do not matter on D_opt: a robot pays a forward per question.

    `problem` is the studio.tuning.objective.Problem of D_opt. Candidates (weight < `below`) are tried from the lightest
    up; each is dropped for good when, with it and all those dropped before set to 0, every D_opt prediction stays
    the same and E (the paper's E_VQA) falls by at most `tolerance` (the α term moves with any weight change, so
    "unchanged" means up to this much; exact zeros always go). Weight-0 questions change nothing and always go.
    """
    w = np.asarray(weights, dtype=np.float64)
    if w.shape != (problem.n_prompts,):
        raise RecognizerError(f"{w.shape[0]} weights for {problem.n_prompts} questions")
    e_before = float(problem.fitness_one(w))
    pred_before = problem.predict(w)[0]
    current = w.copy()
    pruned: list[int] = []
    for i in sorted(np.flatnonzero(w < below), key=lambda i: (w[i], i)):
        trial = current.copy()
        trial[i] = 0.0
        if not trial.sum() > 0:
            break  # never prune the last question
        if w[i] == 0 or (
            np.array_equal(problem.predict(trial)[0], pred_before)
            and problem.fitness_one(trial) >= e_before - tolerance
        ):
            current = trial
            pruned.append(int(i))
    keep = [i for i in range(w.shape[0]) if i not in set(pruned)]
    return Pruning(
        keep=keep,
        pruned=sorted(pruned),
        e_before=e_before,
        e_after=float(problem.fitness_one(current)),
        below=below,
        tolerance=tolerance,
    )


# --- from a tuning run -------------------------------------------------------------------------------------------


def build_from_run(run: Any, **options: Any) -> dict[str, Any]:
    """The recognizer of one setting (opt, one, all) of a studio.tuning.runs.TuningRun: built_from_run's document
    (the same keyword options), without the indices of the prompts it keeps."""
    return built_from_run(run, **options)[0]


def built_from_run(
    run: Any,
    *,
    states: Sequence[str],
    scorer: Any,
    setting: str = "opt",
    d_opt_problem: Any = None,
    prune_below: float = PRUNE_BELOW,
    tolerance: float = PRUNE_TOLERANCE,
    created: str | None = None,
    calibration: Any = None,
    abstain: dec.Abstain | None = None,
    d_eval_problem: Any = None,
) -> tuple[dict[str, Any], list[int]]:
    """The recognizer of one setting (opt, one, all) of a studio.tuning.runs.TuningRun, and the indices of the
    run's prompts it keeps (all of them unless VQA pruning left some out), in the recognizer's order.

    `scorer` is the run's model (it embeds the prompts to fold the ITR direction, and its checksum must be the
    run's). For VQA, `d_opt_problem` (the studio.tuning.objective.Problem of the run's D_opt) enables pruning. Given the
    problems, the card's accuracy of this setting is measured again on what is exported (pruned questions at 0).
    `calibration` and `abstain` come from studio.tuning.evaluate.calibrate; a tuned recognizer always has a band (with
    none given: ties only, so a tie is unsure as tuning counted it).
    """
    if setting not in SETTINGS:
        raise RecognizerError(f"setting must be one of {', '.join(SETTINGS)}, not {setting!r}")
    if scorer.kind != run.kind:
        raise RecognizerError(f"the run is {run.kind} but model {scorer.spec!r} is {scorer.kind}")
    if scorer.weights_sha256 != run.weights_sha256:
        raise RecognizerError(
            f"model {run.model_spec!r} here has weights with sha256 {scorer.weights_sha256[:12]}…, but the run was "
            f"tuned with {run.weights_sha256[:12]}…: re-tune with these weights (`studio tune`) before exporting"
        )
    prompts = list(run.prompts)
    keep = list(range(len(prompts)))
    weights = np.asarray(run.weights[setting], dtype=np.float64)
    exported = weights.copy()  # the full-length weights the exported recognizer amounts to
    pruning = None
    vqa_score = getattr(run, "vqa_score", "answers")
    if run.kind == "vqa" and d_opt_problem is not None and prune_below > 0:
        pr = prune_questions(d_opt_problem, weights, below=prune_below, tolerance=tolerance)
        pruning = pr.record(prompts, weights)
        exported[pr.pruned] = 0.0
        keep = list(pr.keep)
        prompts = [prompts[i] for i in keep]
        weights = weights[keep]
    card = model_card(
        spec=run.model_spec,
        setting=setting,
        project=run.project,
        seed=run.seed,
        engine=run.engine,
        n_opt=len(run.opt_ids),
        n_eval=len(run.eval_ids),
        accuracy={s: {f"d_{split}": v for split, v in row.items()} for s, row in run.accuracies.items()},
        random_weights=bool(getattr(run, "random_weights", False)),
    )
    for split, problem in (("opt", d_opt_problem), ("eval", d_eval_problem)):
        if problem is not None:  # measured on what is exported, by the rule the robot runs
            card["accuracy"].setdefault(setting, {})[f"d_{split}"] = _accuracy(problem, exported, calibration)
    if abstain is None:
        abstain = dec.TIES_ONLY
        card["note"] = _join(
            card["note"],
            "no calibration: cross-validation was not possible, so p is absent; only ties are unsure",
        )
    else:  # what the band promises, as docs/band.md measured it (studio.decision.describe_band)
        card["note"] = _join(card["note"], f"abstention: {dec.describe_band(abstain)}")
    card["tuning"] = {
        "created": run.created,
        "generations_run": run.generations_run,
        "stopped_early": run.stopped,
        "run_file": run.path.name if getattr(run, "path", None) else None,
    }
    text_embeddings = None
    if run.kind == "itr":
        text_embeddings = scorer.embed_texts([p.text for p in prompts])
    doc = build(
        kind=run.kind,
        prompts=prompts,
        weights=weights,
        states=states,
        spec=run.model_spec,
        weights_sha256=run.weights_sha256,
        preprocess=scorer.preprocess_contract(getattr(run, "augment_order", SHIFT_FIRST)),
        card=card,
        text_embeddings=text_embeddings,
        n_rand=run.n_rand,
        max_shift=run.max_shift,
        pruning=pruning,
        created=created,
        calibration=calibration,
        abstain=abstain,
        vqa_score=vqa_score if run.kind == "vqa" else "answers",
    )
    return doc, keep


def _accuracy(problem: Any, weights: np.ndarray, calibration: dec.Calibration | None) -> float:
    """The share of images the exported recognizer labels right before its band (a tie counts wrong): by the
    margin's sign, or, where the calibration has an offset, by p's side of one half as the robot decides."""
    if calibration is None or getattr(calibration, "offset", 0.0) == 0.0:  # K states: no offset
        return float(problem.accuracy(weights))
    labels = dec.decide_margins(calibration.logit(problem.margins(weights)[0]), ties_unsure=True)
    return float(np.mean(labels == problem.labels))


def _join(note: str, more: str) -> str:
    return f"{note} {more}." if note else f"{more[0].upper()}{more[1:]}."


def export_project(
    project: Any,
    *,
    model_spec: str | None = None,
    setting: str = "opt",
    scorer: Any = None,
    device: str | None = None,
    prune_below: float = PRUNE_BELOW,
    tolerance: float = PRUNE_TOLERANCE,
    cache: Any = None,
    run: Any = None,
) -> dict[str, Any]:
    """The recognizer of a studio.project.Project's latest tuning run of `model_spec` (default: the project's), or
    of `run` (a TuningRun of that model: the Export tab's run picker chooses one).

    For VQA the D_opt answers come from the score cache (computed only where missing) to check what pruning
    changes; `cache` is a diskcache.Cache or a folder, None for the default.
    """
    from studio.tuning.runs import latest_run

    spec = model_spec or project.model
    if run is None:
        run = latest_run(project, spec)
    elif run.model_spec != spec:
        raise RecognizerError(f"the chosen run is of model {run.model_spec!r}, not {spec!r}")
    if run is None and setting != "all":
        raise RecognizerError(
            f"project {project.name!r} has no tuning run of model {spec!r}: run "
            f"`studio tune {project.root} --model {spec}` first (or export --setting all, which needs no images)"
        )
    if scorer is None:
        from studio.models import create_scorer

        scorer = create_scorer(spec, device=device)
    if run is None:
        return build_all_untuned(project, scorer)
    if scorer.weights_sha256 != run.weights_sha256:
        build_from_run(run, states=project.states, scorer=scorer)  # refuses, naming both
    opt, ev = run_problems(project, run, scorer, cache)
    return export_from_problems(
        project, run, scorer, opt, ev, setting=setting, prune_below=prune_below, tolerance=tolerance
    )[0]


def run_problems(project: Any, run: Any, scorer: Any, cache: Any = None) -> tuple[Any, Any]:
    """The D_opt and D_eval problems (studio.tuning.objective.Problem; D_eval None when empty) of a run's own
    images, labels, prompts and copies, scored through the cache (computed only where missing)."""
    from studio.scoring.scores import compute_scores
    from studio.tuning.objective import problem_from_scores

    ids = list(run.opt_ids) + list(run.eval_ids)
    images = [(i, project.images_dir / i) for i in ids]
    scores = compute_scores(
        scorer,
        images,
        run.prompts,
        cache,
        n_rand=run.n_rand,
        max_shift=run.max_shift,
        order=getattr(run, "augment_order", SHIFT_FIRST),
    )
    n_opt = len(run.opt_ids)
    vs = run.vqa_score
    k = int(getattr(project, "n_states", 2))
    opt = problem_from_scores(scores, run.opt_labels, np.arange(n_opt), vqa_score=vs, n_states=k)
    ev = (
        problem_from_scores(scores, run.eval_labels, np.arange(n_opt, len(ids)), vqa_score=vs, n_states=k)
        if run.eval_ids
        else None
    )
    return opt, ev


def export_from_problems(
    project: Any,
    run: Any,
    scorer: Any,
    opt: Any,
    ev: Any,
    *,
    setting: str = "opt",
    prune_below: float = PRUNE_BELOW,
    tolerance: float = PRUNE_TOLERANCE,
    fitted: dict[str, Any] | None = None,
) -> tuple[dict[str, Any], list[int]]:
    """The recognizer `studio export` writes from the run's problems, and the run's prompts it keeps
    (built_from_run). `fitted`: the setting → studio.tuning.evaluate.SettingCalibration of calibrate() on `opt`
    with the run's GA settings and seed and the fast engine, when the caller has it already (`studio eval`
    does); None fits it here."""
    if fitted is None:
        from studio.tuning.evaluate import calibrate

        # the k-fold runs `studio eval` and the Results tab make (fast engine, the run's GA settings and seed), so
        # the exported calibration is the one they report
        fitted = calibrate(opt, run.weights, settings=run.ga, engine="fast", seed=run.seed, eval_=None)
    cal = None if fitted is None else fitted[setting]
    return built_from_run(
        run,
        states=project.states,
        scorer=scorer,
        setting=setting,
        d_opt_problem=opt,  # pruning (VQA, prune_below > 0) and the card's D_opt figure on what is exported
        prune_below=prune_below,
        tolerance=tolerance,
        calibration=None if cal is None else cal.calibration,
        abstain=None if cal is None else cal.abstain,
        d_eval_problem=ev,
    )


def exported_verdicts(
    doc: dict[str, Any], keep: Sequence[int], problem: Any, embeddings: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(margins, labels, p, unsure) of a binary recognizer document on the images of `problem`, decided by the
    runtime's own arithmetic: ITR from the images' copy embeddings (N, N_rand, d) and the file's folded direction
    (studio.recognizer.format.itr_scores), VQA from the kept questions' shares and valid mask
    (studio.decision.vqa_scores with the file's weights and rule), each image then by
    studio.decision.verdict_of_score. Given the model outputs a robot computes for these images, p is the robot's
    p bit for bit — what `studio eval` reports, so it describes the file `studio export` writes, pruning included."""
    from studio.recognizer.format import decode_directions, itr_scores
    from studio.recognizer.migrate import migrate

    doc = migrate(json.loads(json.dumps(doc)))  # as Recognizer.from_document reads it
    if len(doc["states"]) != 2:
        raise RecognizerError("exported_verdicts decides binary recognizers; K states go through evaluate_k")
    if doc["kind"] == "itr":
        if embeddings is None:
            raise RecognizerError("an ITR recognizer's verdicts need the images' copy embeddings")
        scores = itr_scores(embeddings, decode_directions(doc)[:, 0])
    else:
        w = np.array([p["weight"] for p in doc["prompts"]], dtype=np.float64)
        cols = list(keep)
        scores = dec.vqa_scores(problem.raw[:, cols], problem.valid[:, cols], w, str(doc["decision"]["rule"]))
    calibration = None if doc.get("calibration") is None else dec.Calibration.from_json(doc["calibration"])
    abstain = None if doc.get("abstain") is None else dec.Abstain.from_json(doc["abstain"])
    threshold = float(doc["decision"]["threshold"])
    rows = [dec.verdict_of_score(s, threshold, calibration, abstain) for s in scores]
    margins = np.array([r[0] for r in rows], dtype=np.float64)
    labels = np.array([r[1] for r in rows], dtype=np.int8)
    p = np.array([np.nan if r[2] is None else r[2] for r in rows], dtype=np.float64)
    unsure = np.array([r[3] for r in rows], dtype=bool)
    return margins, labels, p, unsure


def build_all_untuned(project: Any, scorer: Any, *, created: str | None = None) -> dict[str, Any]:
    """ALL straight from the templates: equal weights need no labelled image at all, which is how the paper's
    Fetch robot ran (ITR, ALL). The model card says no data was used, so nobody mistakes it for a tuned one."""
    prompts = project.prompts(scorer.kind)
    settings = project.settings
    card = model_card(
        spec=scorer.spec,
        setting="all",
        project=project.name,
        note="ALL built from the templates alone: no tuning run, no labelled images, no measured accuracy.",
        random_weights=bool(getattr(scorer, "random_weights", False)),
    )
    return build(
        kind=scorer.kind,
        prompts=prompts,
        weights=[1.0] * len(prompts),
        states=project.states,
        spec=scorer.spec,
        weights_sha256=scorer.weights_sha256,
        preprocess=scorer.preprocess_contract(str(settings.get("augment_order", SHIFT_FIRST))),
        card=card,
        text_embeddings=scorer.embed_texts([p.text for p in prompts]) if scorer.kind == "itr" else None,
        n_rand=int(settings.get("n_rand", 5)),
        max_shift=float(settings.get("max_shift", 0.1)),
        created=created,
    )
