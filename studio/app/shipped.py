"""ALL recognizers of the paper's robot from the shipped projects, in one step (the Export tab's button).

The paper's Fetch robot ran ITR with ALL: equal weights over the templates, which needs no image and no tuning run
(studio.recognizer.build_all_untuned). The shipped projects (projects/) carry those templates, so the three the
simulated robot patrols with can be made from any project, as README's loop over `studio export` does.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

#: The simulated robot's stations: refrigerator, cabinet and room door.
ROBOT_PROJECTS = ("refrigerator", "cabinet", "room")


def export_shipped_all(
    spec: str, dest: str | Path, *, scorer: Any = None, names=ROBOT_PROJECTS
) -> list[Path]:
    """One ALL recognizer of `spec` per shipped project in `names`, saved (validated, atomically) under `dest`."""
    from studio import recognizer as rec
    from studio.project import load_project
    from studio.tuning.export import build_all_untuned
    from studio.tuning.runs import model_slug

    if scorer is None:
        from studio.runtime import shared_scorer

        scorer = shared_scorer(spec)
    dest = Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    out = []
    for name in names:
        project = load_project(name)
        path = dest / f"{name}-{model_slug(spec)}-all.json"
        rec.save(build_all_untuned(project, scorer), path)
        out.append(path)
    return out
