"""The self-contained demo project: refrigerator images rendered by the simulator, labelled and split.

`make run` opens this project on a fresh machine, so it must be made from nothing but installed packages: the
head camera renders the fridge open and closed, and the lead's project API imports the ImageFolder with labels
and a seeded opt/eval split. Rendered images go to a temporary folder first and only the project keeps copies.
"""

from __future__ import annotations

import tempfile
from collections.abc import Callable
from pathlib import Path

from studio.project import PROJECT_FILE, Project, ProjectError, create_project
from studio.sim.render import render_dataset

DEMO_STATION = "fridge"
DEMO_TEMPLATE = "refrigerator"  # the paper's template set for this state


def make_demo_project(
    root: str | Path,
    *,
    per_state: int = 20,
    opt_per_state: int | None = None,
    seed: int = 0,
    progress: Callable[[int, int], None] | None = None,
) -> Project:
    """Create the demo project at `root`; refuses to touch an existing project.

    By default half the images of each state (at most the paper's 10) go to D_opt and the rest to D_eval.
    """
    root = Path(root)
    if opt_per_state is None:
        opt_per_state = min(10, per_state // 2)
    if (root / PROJECT_FILE).exists():
        raise ProjectError(f"{root}: a project already exists here; remove it to make the demo again")
    if not 1 <= opt_per_state < per_state:
        raise ValueError(
            f"opt_per_state ({opt_per_state}) must be at least 1 and below per_state ({per_state}) to leave eval images"
        )
    with tempfile.TemporaryDirectory(prefix="studio-demo-") as tmp:
        render_dataset(tmp, seed=seed, per_state=per_state, stations=[DEMO_STATION], progress=progress)
        return create_project(
            root,
            positive="open",
            negative="closed",
            template=DEMO_TEMPLATE,
            images_from=Path(tmp) / DEMO_STATION,
            opt_per_state=opt_per_state,
            seed=seed,
            name="demo",
        )
