"""Re-tuning benchmark: what one re-tune of a project costs — the main GA run, the 5 fold runs of `studio eval`, and
the calibration fitted on their out-of-fold margins — beside one GA run, in CPU seconds at the paper's settings
(300 × 1000, N_Q = 80, N_V = 20). The target is ≤ 1 s on a 2-CPU machine, so that active labelling can re-tune
after every label. `python -m studio.bench.tune` (and `make bench`, after the GA table).

The fold runs are timed both ways: one after the other (as `cross_validate` ran them), and together through
`studio.tuning.ga.optimise_many`, which gives each fold exactly the same run. Calibration is timed through
`studio.tuning.evaluate.calibrate` (k-fold runs + fit) when that function exists; without it the line says so.
"""

from __future__ import annotations

import os
import statistics
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from studio.bench.ga import _machine, _one_blas_thread, planted_itr, planted_vqa
from studio.tuning.ga import GASettings, all_weights, one_weights, optimise, optimise_many
from studio.tuning.objective import Problem

TARGET_S = 1.0
K = 5


def _cpu(fn: Callable[[], Any], reps: int) -> list[float]:
    out = []
    for _ in range(reps):
        t0 = time.process_time()
        fn()
        out.append(time.process_time() - t0)
    return out


def _fold_problems(problem: Problem, seed: int) -> tuple[list[np.ndarray], list[Problem]]:
    from studio.tuning.evaluate import stratified_folds

    folds = stratified_folds(problem.labels, K, seed)
    rows = np.arange(problem.n_images)
    return folds, [problem.subset(np.setdiff1d(rows, f)) for f in folds]


def tasks(problem: Problem, settings: GASettings, seed: int = 0) -> dict[str, Callable[[], Any] | None]:
    """The timed lines for one problem; None where this checkout lacks the step (calibration)."""
    from studio.tuning import evaluate

    folds, train = _fold_problems(problem, seed)
    seeds = [seed + f for f in range(len(folds))]

    def main_run() -> Any:
        return optimise(problem, "fast", settings, seed=seed)

    def sequential() -> None:
        main_run()
        evaluate.cross_validate(problem, folds, settings=settings, seed=seed)

    def together() -> None:
        main_run()
        optimise_many(train, "fast", settings, seeds=seeds)

    calibrate = getattr(evaluate, "calibrate", None)

    def calibrated() -> None:
        w = main_run().best_weights
        weights = {"opt": w, "one": one_weights(problem), "all": all_weights(problem)}
        calibrate(problem, weights, settings=settings, seed=seed, k=K)

    return {
        "one GA run": main_run,
        f"main GA + {K} folds, one after the other": sequential,
        f"main GA + {K} folds together (optimise_many)": together,
        f"main GA + calibrate() ({K} folds + fit)": calibrated if calibrate is not None else None,
    }


def run(reps: int = 2, settings: GASettings | None = None) -> dict[str, Any]:
    settings = settings or GASettings()
    problems = {
        "ITR": planted_itr(n_opt=20, n_eval=2, n_pairs=40, seed=0).opt,
        "VQA": planted_vqa(n_opt=20, n_eval=2, n_questions=80, seed=0).opt,
    }
    rows: dict[str, dict[str, list[float] | None]] = {}
    with _one_blas_thread():
        for kind, problem in problems.items():
            optimise(problem, "fast", GASettings(population=20, generations=3))  # warm NumPy's first calls
            for name, fn in tasks(problem, settings).items():
                rows.setdefault(name, {})[kind] = None if fn is None else _cpu(fn, reps)
    return {"settings": settings, "problems": problems, "rows": rows, "reps": reps}


def main(argv: list[str] | None = None) -> None:
    reps = int(os.environ.get("REPS", "2"))
    res = run(reps=reps)
    s = res["settings"]
    print(
        f"Re-tuning benchmark: population {s.population} × {s.generations} generations, N_Q = 80, N_V = 20 "
        f"(planted problems), {K}-fold, CPU seconds (best of {reps}; REPS=n for more), BLAS on one thread"
    )
    print(f"machine: {_machine()}")
    print()
    header = f"{'task':48s}  {'ITR cpu s':>9}  {'VQA cpu s':>9}  {'target':>7}"
    print(header)
    print("-" * len(header))
    missing = []
    for name, cells in res["rows"].items():
        out = []
        for kind in ("ITR", "VQA"):
            times = cells.get(kind)
            out.append(f"{'n/a':>9}" if times is None else f"{min(times):9.3f}")
        if all(cells.get(k) is None for k in ("ITR", "VQA")):
            missing.append(name)
        target = f"≤ {TARGET_S:.0f} s" if ("calibrate" in name or "together" in name) else ""
        print(f"{name:48s}  " + "  ".join(out) + f"  {target:>7}")
    print("-" * len(header))
    for name in missing:
        print(
            f"{name}: not timed — this checkout has no studio.tuning.evaluate.calibrate (the calibration fit); "
            "the line above it is the GA part of that cost"
        )
    one = res["rows"]["one GA run"]
    together = res["rows"][f"main GA + {K} folds together (optimise_many)"]
    for kind in ("ITR", "VQA"):
        if one.get(kind) and together.get(kind):
            print(
                f"{kind}: main GA + {K} folds = {min(together[kind]) / min(one[kind]):.1f} × one GA run "
                f"({statistics.mean(together[kind]):.3f} s mean)"
            )


if __name__ == "__main__":
    main()
