"""From a project and a scorer to problems, a tuning run and its evaluation: the glue the CLI and the app share.

Scores come from the cache (studio.scoring.scores), so tuning again or evaluating costs no model work once the images
and prompts have been scored.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime, timezone
from typing import Any

import numpy as np

from studio.tuning.evaluate import DEFAULT_FOLDS, Evaluation, evaluate
from studio.tuning.ga import GAResult, GASettings, all_weights, one_weights, optimise
from studio.tuning.objective import Problem, problem_from_scores
from studio.tuning.runs import SETTINGS, RunError, TuningRun


@dataclass
class TuningData:
    """A project's score matrices for one model, split into D_opt and D_eval problems."""

    kind: str
    scores: Any  # studio.scoring.scores.ITRScores or VQAScores, rows: D_opt images, then D_eval images
    opt: Problem
    eval: Problem | None
    opt_ids: list[str]
    eval_ids: list[str]
    embeddings_opt: np.ndarray | None = None  # ITR: (N_opt, N_rand, d)
    embeddings_eval: np.ndarray | None = None
    vqa_score: str = "answers"  # VQA: how the problems read the answers (studio.models.answers.VQA_SCORES)


def collect(
    project: Any,
    scorer: Any,
    *,
    cache: Any = None,
    progress: Callable[[int, int], None] | None = None,
    batch_map: Any = None,
    vqa_score: str = "answers",
) -> TuningData:
    """Score the project's labelled images with the scorer's prompt set (its kind decides which) and build the
    problems. Unlabelled images take no part. vqa_score: "answers" (the paper's answer counting) or "p_yes"
    (P(yes), continuous); the cache holds both, so switching costs no model work. ITR ignores it."""
    from studio.models.answers import check_vqa_score
    from studio.scoring.scores import compute_scores

    check_vqa_score(vqa_score)
    kind = scorer.kind
    if kind != "vqa":
        vqa_score = "answers"
    prompts = project.prompts(kind)
    if not prompts:
        raise ValueError(f"project {project.name!r} has no {kind.upper()} prompts; add templates for {kind}")
    opt_entries = project.labelled("opt")
    eval_entries = project.labelled("eval")
    if not opt_entries:
        raise ValueError(
            f"project {project.name!r} has no labelled images in D_opt: label some before tuning"
        )
    entries = opt_entries + eval_entries
    images = [(e.file, project.image_path(e)) for e in entries]
    settings = getattr(project, "settings", {}) or {}
    kwargs = {"max_shift": settings["max_shift"]} if "max_shift" in settings else {}
    if batch_map is not None:  # studio.scoring.scores.BatchMap: e.g. studio.scoring.ray_pool.RayScoring
        kwargs["batch_map"] = batch_map
    kwargs["order"] = settings.get("augment_order", "shift-then-resize")
    scores = compute_scores(
        scorer, images, prompts, cache, n_rand=int(settings.get("n_rand", 5)), progress=progress, **kwargs
    )
    n_opt = len(opt_entries)
    opt_rows = np.arange(n_opt)
    eval_rows = np.arange(n_opt, len(entries))
    k = int(getattr(project, "n_states", 2))
    opt = problem_from_scores(
        scores, [e.label for e in opt_entries], opt_rows, vqa_score=vqa_score, n_states=k
    )
    ev = (
        problem_from_scores(
            scores, [e.label for e in eval_entries], eval_rows, vqa_score=vqa_score, n_states=k
        )
        if eval_entries
        else None
    )
    emb = getattr(scores, "embeddings", None) if kind == "itr" else None
    return TuningData(
        kind=kind,
        scores=scores,
        opt=opt,
        eval=ev,
        opt_ids=[e.file for e in opt_entries],
        eval_ids=[e.file for e in eval_entries],
        embeddings_opt=None if emb is None else np.asarray(emb)[opt_rows],
        embeddings_eval=None if emb is None or not eval_entries else np.asarray(emb)[eval_rows],
        vqa_score=vqa_score,
    )


def _figures(data: TuningData, weights: dict[str, np.ndarray]) -> tuple[dict, dict]:
    acc, obj = {}, {}
    for s in SETTINGS:
        acc[s], obj[s] = {}, {}
        for split, problem in (("opt", data.opt), ("eval", data.eval)):
            if problem is None:
                acc[s][split] = obj[s][split] = None
                continue
            acc[s][split] = float(problem.accuracy(weights[s]))
            e = float(problem.fitness(weights[s][None])[0])
            obj[s][split] = e if np.isfinite(e) else None
    return acc, obj


def make_run(project: Any, scorer: Any, data: TuningData, result: GAResult) -> TuningRun:
    """A TuningRun (not yet saved) from a GA result on `data`."""
    weights = {"opt": result.best_weights, "one": one_weights(data.opt), "all": all_weights(data.opt)}
    accuracies, objectives = _figures(data, weights)
    settings = getattr(project, "settings", {}) or {}
    return TuningRun(
        model_spec=scorer.spec,
        kind=data.kind,
        weights_sha256=getattr(scorer, "weights_sha256", "") or "",
        prompts=list(data.scores.prompts),
        weights=weights,
        ga=result.settings,
        engine=result.engine,
        seed=result.seed,
        history=list(result.history),
        opt_ids=data.opt_ids,
        eval_ids=data.eval_ids,
        opt_labels=[int(v) for v in data.opt.labels],
        eval_labels=[] if data.eval is None else [int(v) for v in data.eval.labels],
        accuracies=accuracies,
        objectives=objectives,
        project=project.name,
        created=datetime.now(timezone.utc).isoformat(timespec="microseconds"),
        n_rand=int(settings.get("n_rand", 5)),
        max_shift=float(settings.get("max_shift", 0.1)),
        augment_order=str(settings.get("augment_order", "shift-then-resize")),
        random_weights=bool(getattr(scorer, "random_weights", False)),
        generations_run=result.generations_run,
        stopped=result.stopped,
        seconds=result.seconds,
        vqa_score=data.vqa_score,
    )


def tune(
    project: Any,
    scorer: Any,
    *,
    data: TuningData | None = None,
    cache: Any = None,
    engine: str = "fast",
    settings: GASettings | None = None,
    seed: int | None = None,
    callback: Callable | None = None,
    stop: Any = None,
    progress: Callable[[int, int], None] | None = None,
) -> TuningRun:
    """Run the GA on the project's D_opt and return the run (save it with studio.tuning.runs.save_run).

    seed: the project's settings.seed unless given.
    """
    data = data or collect(project, scorer, cache=cache, progress=progress)
    if seed is None:
        seed = int((getattr(project, "settings", {}) or {}).get("seed", 0))
    result = optimise(data.opt, engine, settings or GASettings(), seed=seed, callback=callback, stop=stop)
    return make_run(project, scorer, data, result)


def check_run_matches(run: TuningRun, data: TuningData) -> list[str]:
    """Refuse a run whose prompts are not the project's current ones; list softer differences as notes."""
    current = [(p.text, p.polarity, p.pair, p.state) for p in data.scores.prompts]
    saved = [(p.text, p.polarity, p.pair, p.state) for p in run.prompts]
    if current != saved:
        where = f" ({run.path})" if run.path else ""
        raise RunError(
            f"the project's {data.kind.upper()} prompts changed since the latest run of {run.model_spec}{where}: "
            f"{len(saved)} prompts then, {len(current)} now; run `studio tune` again"
        )
    notes = []
    tuned_on = sorted(set(run.opt_ids) & set(data.eval_ids))
    if tuned_on:
        shown = ", ".join(tuned_on[:3]) + (", …" if len(tuned_on) > 3 else "")
        notes.append(
            f"{len(tuned_on)} D_eval image(s) were in D_opt when the run was tuned ({shown}): OPT and ONE were "
            "chosen on them, so the D_eval figures are not held out; run `studio tune` again"
        )
    if run.opt_ids != data.opt_ids:
        notes.append("D_opt changed since the run was tuned: OPT's weights are scored on the current D_opt")
    if run.eval_ids != data.eval_ids:
        notes.append("D_eval changed since the run was tuned; the figures use the current D_eval")
    return notes


def check_weights_match(run: TuningRun, scorer: Any) -> None:
    """RunError when `scorer`'s weights differ from the run's (as export refuses); both sha256 are named."""
    have = getattr(scorer, "weights_sha256", "") or ""
    if run.weights_sha256 and have != run.weights_sha256:
        where = f" ({run.path})" if run.path else ""
        raise RunError(
            f"model {run.model_spec!r} here has weights with sha256 {have}, but the run{where} was tuned with "
            f"{run.weights_sha256}: its figures would not describe these weights — re-tune with them "
            "(`studio tune`) before evaluating"
        )


def evaluate_run(
    project: Any,
    run: TuningRun,
    scorer: Any,
    *,
    data: TuningData | None = None,
    cache: Any = None,
    k: int = DEFAULT_FOLDS,
    engine: str = "fast",
    progress: Callable[[int, int], None] | None = None,
) -> tuple[Evaluation, list[str]]:
    """The evaluation table of a saved run on the project's current images, and notes about what changed.

    Refuses (RunError naming both sha256) when the model's weights are not the ones the run was tuned with: the
    tuned prompt weights belong to those, and the table would describe a recognizer nobody can export. The problems
    read VQA the way the run was tuned (its vqa_score); `data` collected the other way is rebuilt from the cache."""
    check_weights_match(run, scorer)
    if data is None or data.vqa_score != run.vqa_score:
        data = collect(project, scorer, cache=cache, progress=progress, vqa_score=run.vqa_score)
    notes = check_run_matches(run, data)
    fitted: dict[str, Any] = {}
    ev = evaluate(
        data.opt,
        data.eval,
        run.weights,
        settings=run.ga,
        engine=engine,
        seed=run.seed,
        k=k,
        embeddings_opt=data.embeddings_opt,
        embeddings_eval=data.embeddings_eval,
        project=project.name,
        model_spec=run.model_spec,
        random_weights=run.random_weights or bool(getattr(scorer, "random_weights", False)),
        states=list(getattr(project, "states", ()) or ()),
        fitted_out=fitted,
    )
    if fitted and data.eval is not None and data.opt.n_states == 2:
        describe_exported(project, run, scorer, data, ev, fitted if engine == "fast" else None)
    return ev, notes


def describe_exported(
    project: Any, run: TuningRun, scorer: Any, data: TuningData, ev: Evaluation, fitted: dict[str, Any] | None
) -> None:
    """Make `ev`'s D_eval calibration figures (p per image, Brier, ECE, coverage) those of the recognizers
    `studio export` writes for each setting — VQA questions pruned, ITR prompts folded into one direction,
    decided by the runtime's arithmetic (studio.tuning.export.exported_verdicts) — so the p `studio eval` reports
    for an image is the exported recognizer's p bit for bit. `fitted`: the k-fold calibrations export would fit
    (None: fit them here with the fast engine, as export does)."""
    from studio import decision as dec
    from studio.tuning.evaluate import calibrate, eval_metrics
    from studio.tuning.export import export_from_problems, exported_verdicts

    if fitted is None:
        fitted = calibrate(
            data.opt, run.weights, settings=run.ga, engine="fast", seed=run.seed, eval_=data.eval
        )
        if fitted is None:
            return
        ev.calibration = {s: c.to_json() for s, c in fitted.items()}
    y = data.eval.labels
    for s in SETTINGS:
        doc, keep = export_from_problems(project, run, scorer, data.opt, data.eval, setting=s, fitted=fitted)
        margins, labels, p, unsure = exported_verdicts(doc, keep, data.eval, data.embeddings_eval)
        block = ev.calibration[s]["eval"]
        block["p"] = p.tolist()
        block.update(eval_metrics(dec.decide_margins(margins, ties_unsure=True), labels, p, unsure, y))
