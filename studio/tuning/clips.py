"""A continuous project's pipeline: sampled frames → similarities (the score cache) → OPT / ONE / ALL → a run file
→ the recognizer.

Frames arrive already sampled (the CLI reads the clip's source through studio.runtime.sources and keeps
`n_frames` of them evenly spaced in time, `sample_times`); they are scored as ITR images are for the discrete
method (compute_scores, N_rand copies each, cached by content), so a re-run scores nothing twice. The run file
(`<project>/runs/continuous-<model>.json`) keeps everything export and eval need: the prompts, each setting's
weights, their levels and their fit errors on the opt and eval clips.
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from studio.atomic import write_text_atomic
from studio.recognizer import continuous as rc
from studio.tuning.continuous import (
    Clip,
    ClipError,
    ContinuousProblem,
    all_weights,
    curves,
    one_weights,
    opt_weights,
    report,
    summary,
)
from studio.tuning.ga_types import GASettings

#: ALL from the templates alone has measured no levels: progress is 0.5 where the end-state and start-state
#: prompts score alike (the discrete threshold 0) and spans ±TEMPLATE_SPAN of weighted cosine either side.
TEMPLATE_SPAN = 0.02


def sample_times(
    times: Sequence[float], n: int, start: float | None = None, end: float | None = None
) -> list[int]:
    """Indices of `n` frames evenly spaced in time over [start, end] (default: the whole clip), each the frame
    nearest its target time, in order and without repeats (fewer when the clip has fewer frames)."""
    t = np.asarray(times, dtype=np.float64)
    lo = t[0] if start is None else start
    hi = t[-1] if end is None else end
    inside = np.nonzero((t >= lo - 1e-9) & (t <= hi + 1e-9))[0]
    if inside.size < 3:
        raise ClipError(f"the clip has {inside.size} frames in [{lo:g}, {hi:g}] s; it needs at least 3")
    targets = np.linspace(t[inside[0]], t[inside[-1]], n)
    picks = inside[np.abs(t[inside][None, :] - targets[:, None]).argmin(axis=1)]
    return list(dict.fromkeys(int(i) for i in picks))


def score_clips(
    scorer: Any,
    clips: Sequence[tuple[str, Sequence[float], Sequence[np.ndarray], float | None]],
    prompts: Sequence[Any],
    *,
    cache: Any = None,
    n_rand: int = 5,
    max_shift: float = 0.1,
    order: str = "resize-then-shift",
    progress: Callable[[int, int], None] | None = None,
) -> tuple[list[Clip], np.ndarray]:
    """(name, times, frames, halfway) per clip → Clips of similarities (frames × prompts), and the text embeddings."""
    from studio.scoring.scores import compute_scores

    if scorer.kind != "itr":
        raise ClipError(
            f"continuous states weight similarities: model {scorer.spec!r} is {scorer.kind}, not itr"
        )
    images = [(f"{name}/{i}", frame) for name, _, frames, _ in clips for i, frame in enumerate(frames)]
    scores = compute_scores(
        scorer, images, prompts, cache, n_rand, progress, max_shift=max_shift, order=order
    )
    out, row = [], 0
    for name, times, frames, halfway in clips:
        out.append(
            Clip(name, scores.b[row : row + len(frames)], np.asarray(times, dtype=np.float64), halfway)
        )
        row += len(frames)
    return out, scores.text_embeddings


def run_path(root: Path, model: str) -> Path:
    return Path(root) / "runs" / f"continuous-{re.sub(r'[^A-Za-z0-9._-]+', '_', model)}.json"


def tune(
    clips: Sequence[Clip],
    splits: Sequence[str],
    polarity: np.ndarray,
    *,
    engine: str = "fast",
    settings: GASettings | None = None,
    seed: int = 0,
    callback: Any = None,
    prompts: Sequence[Any] = (),
    stop: Any = None,
) -> dict[str, Any]:
    """OPT (the GA on the opt clips), ONE and ALL, each with its levels and its fit on opt and eval clips;
    `prompts` (text, polarity) are recorded so export can refuse a run whose prompts have changed since. `stop`
    (an Event, as the app's Stop sets) ends the GA early, keeping the best weights found so far."""
    train = [c for c, s in zip(clips, splits, strict=True) if s == "opt"]
    held = [c for c, s in zip(clips, splits, strict=True) if s == "eval"]
    if not train:
        raise ClipError(
            "no clip in split 'opt': the GA needs clips to tune on (`studio clips add --split opt`)"
        )
    problem = ContinuousProblem(tuple(train), polarity)
    test = ContinuousProblem(tuple(held), polarity) if held else None
    ga = opt_weights(problem, engine, settings, seed, callback=callback, stop=stop)
    out: dict[str, Any] = {
        "prompts": [[p.text, int(p.polarity)] for p in prompts],
        "settings": {},
        "ga": {
            "engine": engine,
            "seed": seed,
            "settings": (settings or GASettings()).to_dict(),
            "best_fitness": ga.best_fitness,
            "generations_run": ga.generations_run,
            "stopped": bool(ga.stopped),
        },
    }
    for name, w in (("opt", ga.best_weights), ("one", one_weights(problem)), ("all", all_weights(problem))):
        row: dict[str, Any] = {"weights": [float(x) for x in w]}
        try:
            row["levels"] = list(problem.levels(w))
        except ClipError as err:
            row["levels"], row["levels_error"] = None, str(err)
        row["fit"] = {"opt": _summary_json(problem, w)}
        if test is not None:
            row["fit"]["eval"] = _summary_json(test, w)
            row["eval_clips"] = [
                {"name": r.name, "fit_error": r.fit_error, "halfway": r.halfway, "labelled": r.labelled}
                for r in report(test, w)
            ]
        out["settings"][name] = row
    out["n_opt"], out["n_eval"] = len(train), len(held)
    w_opt = np.asarray(out["settings"]["opt"]["weights"])
    out["curves"] = {
        split: curves(p, w_opt) for split, p in (("opt", problem), ("eval", test)) if p is not None
    }
    return out


def _summary_json(problem: ContinuousProblem, w: np.ndarray) -> dict[str, Any]:
    return summary(report(problem, w))


def save_run(path: Path, run: dict[str, Any]) -> Path:
    return write_text_atomic(path, json.dumps(run, indent=2) + "\n")


def load_run(path: Path) -> dict[str, Any]:
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ClipError(f"{path}: no tuning run yet; run `studio clips tune` first") from None
    except (OSError, ValueError) as err:
        raise ClipError(f"{path}: the run file cannot be read ({err})") from None


def export(
    project: Any,
    scorer: Any,
    setting: str = "opt",
    run: dict[str, Any] | None = None,
    *,
    created: str | None = None,
) -> dict[str, Any]:
    """The continuous recognizer of a run's setting, or (no run, setting 'all') ALL from the templates alone."""
    from studio.tuning.freeze import model_card

    if setting not in rc.SETTINGS:
        raise ClipError(f"setting must be one of {', '.join(rc.SETTINGS)}, not {setting!r}")
    prompts = project.prompts()
    s = project.settings
    random = bool(getattr(scorer, "random_weights", False))
    if run is None:
        if setting != "all":
            raise ClipError(
                f"setting {setting!r} needs a tuning run (`studio clips tune`); only 'all' needs none"
            )
        if {p.polarity for p in prompts} != {1, -1}:
            raise ClipError(
                "ALL from the templates alone needs prompts of both states (a '[end, start]' slot): with one "
                "state only there is no level to measure progress from; tune on clips instead"
            )
        weights, levels = [1.0] * len(prompts), (-TEMPLATE_SPAN, TEMPLATE_SPAN)
        note = (
            "ALL built from the templates alone: no clip scored, no tuning. Progress is 0.5 where the end- and "
            f"start-state prompts score alike and spans ±{TEMPLATE_SPAN} of weighted cosine: levels not measured."
        )
        fit: dict[str, Any] = {}
        n_opt = n_eval = 0
        seed = engine = None
    else:
        if [[p.text, p.polarity] for p in prompts] != run["prompts"]:
            raise ClipError("the project's prompts changed since the run: tune again before exporting")
        row = run["settings"][setting]
        if row["levels"] is None:
            raise ClipError(f"setting {setting!r} cannot be exported: {row.get('levels_error')}")
        weights, levels = row["weights"], tuple(row["levels"])
        fit = {name: r["fit"] for name, r in run["settings"].items()}
        fit = {name: {split: v["fit_error"] for split, v in f.items()} for name, f in fit.items()}
        note, n_opt, n_eval = "", run["n_opt"], run["n_eval"]
        seed, engine = (run["ga"]["seed"], run["ga"]["engine"]) if setting == "opt" else (None, None)
    card = model_card(
        spec=scorer.spec,
        setting=setting,
        project=project.name,
        seed=seed,
        engine=engine,
        n_opt=n_opt,
        n_eval=n_eval,
        note=note,
        random_weights=random,
    )
    card.pop("accuracy")
    card["fit_error"] = fit
    lo, hi = levels
    return rc.build(
        prompts=prompts,
        weights=weights,
        states=(project.start_state, project.end_state),
        spec=scorer.spec,
        weights_sha256=scorer.weights_sha256,
        preprocess=scorer.preprocess_contract(str(s.get("augment_order", "resize-then-shift"))),
        text_embeddings=scorer.embed_texts([p.text for p in prompts]),
        levels=(max(-1.0, lo), min(1.0, hi)),
        card=card,
        n_rand=int(s.get("n_rand", 5)),
        max_shift=float(s.get("max_shift", 0.1)),
        created=created,
    )


def describe(doc: dict[str, Any], path: Any = None) -> str:
    """A few lines about an exported continuous recognizer."""
    card = doc["model_card"]
    used = sum(1 for p in doc["prompts"] if p["weight"] > 0)
    lines = [
        f"{'wrote ' + str(path) + ': ' if path else ''}continuous recognizer {doc['states']['start']!r} → "
        f"{doc['states']['end']!r}, model {doc['model']['spec']}, setting {card['setting']}, "
        f"{len(doc['prompts'])} prompts ({used} with weight > 0)",
        f"  progress = (weighted similarity − {doc['progress']['low']:.5g}) / "
        f"({doc['progress']['high']:.5g} − {doc['progress']['low']:.5g}), clipped to [0, 1]; events "
        + ", ".join(f"{k} at {v:g}" for k, v in doc["events"].items()),
    ]
    fit = card["fit_error"].get(card["setting"])
    if fit:
        lines.append("  mean fit error: " + ", ".join(f"{k} {v:.4f}" for k, v in fit.items()))
    if card["random_weights"]:
        lines.append(f"  WARNING: {doc['model']['spec']} has random weights: this progress means nothing")
    return "\n".join(lines)
