"""A new project: the folder made from the paper's template sets, optionally filled from an image folder.

Kept apart from folder.py (opening and editing) because creating is done once, and is the one place that reads the
paper's twelve template sets and copies a user's folder of images in.
"""

from __future__ import annotations

import json
import os
import random
from pathlib import Path
from typing import Any

from studio import imageio
from studio.project.folder import PROJECT_FILE, Project
from studio.project.format import (
    DEFAULT_MODEL,
    DEFAULT_SETTINGS,
    KINDS,
    NEW_PROJECT_ORDER,
    ImageEntry,
    ProjectError,
    check_state_names,
)
from studio.project.untrusted import printable
from studio.prompts import TemplateError


def paper_templates() -> dict[str, Any]:
    """The paper's twelve states and their template sets (studio/paper_templates.json)."""
    return json.loads((Path(__file__).parents[1] / "paper_templates.json").read_text(encoding="utf-8"))[
        "states"
    ]


def create_project(
    root: str | os.PathLike,
    *,
    positive: str = "open",
    negative: str = "closed",
    template: str | None = None,
    images_from: str | os.PathLike | None = None,
    opt_per_state: int = 10,
    seed: int = 0,
    model: str = DEFAULT_MODEL,
    name: str | None = None,
    more_states: list[str] | tuple[str, ...] = (),
) -> Project:
    """Create a project folder; optionally import an ImageFolder (<folder>/<state name>/*.jpg) and split it.

    `opt_per_state` images of each state go to D_opt (the paper used 10), the rest to D_eval, drawn with `seed`.
    `more_states`: the states after positive and negative, for K ≥ 3 (`studio new DIR --states red,yellow,green`).
    """
    root = Path(root)
    if (root / PROJECT_FILE).exists():
        raise ProjectError(f"{root}: a project already exists here; open it instead of creating it")
    # Checked here as load_project checks them, so a new project can always be opened again.
    for key, value in (("opt_per_state", opt_per_state), ("seed", seed)):
        if not isinstance(value, int) or isinstance(value, bool) or value < 0:
            raise ProjectError(f"{key} must be a non-negative integer, not {value!r}")
    vqa: list[str] = []
    itr: list[str] = []
    if template is not None:
        states = paper_templates()
        if template not in states:
            raise ProjectError(f"unknown template set {template!r}; choose one of: {', '.join(states)}")
        vqa, itr = list(states[template]["vqa"]), list(states[template]["itr"])
    project = Project(
        root=root,
        name=name or printable(root.name),
        positive=positive,
        negative=negative,
        vqa_templates=vqa,
        itr_templates=itr,
        model=model,
        settings={
            **DEFAULT_SETTINGS,
            "augment_order": NEW_PROJECT_ORDER,
            "opt_per_state": opt_per_state,
            "seed": seed,
        },
        more_states=list(more_states),
    )
    if project.positive == project.negative:
        raise ProjectError("the two states must differ")
    if more_states:
        check_state_names(project.states)
        if template is not None:
            raise ProjectError(
                f"the paper's template sets are for two states; write {project.n_states} states' templates "
                f"yourself, e.g. 'Is the light [{', '.join(project.states)}]?'"
            )
    if images_from is not None:  # before anything is copied: a wrong folder must leave nothing behind
        _image_folder_states(project, Path(images_from))
    for kind in KINDS:  # a new project must not start with templates that do not expand
        if project.templates(kind):
            try:
                project.prompts(kind)
            except TemplateError as err:
                raise ProjectError(f"{kind} templates: {err}") from None
    if images_from is not None:
        project.import_problems = import_image_folder(
            project, images_from, opt_per_state=opt_per_state, seed=seed
        )
    project.save()
    return project


def import_image_folder(
    project: Project, folder: str | os.PathLike, *, opt_per_state: int = 10, seed: int = 0
) -> list[str]:
    """Copy <folder>/<positive>/* and <folder>/<negative>/* into the project with labels and a seeded split.

    Returns the problems (one line per file left out); every usable image is imported.
    """
    folder = Path(folder)
    problems: list[str] = []
    rng = random.Random(seed)
    for label, state, sub in _image_folder_states(project, folder):
        # Links too, dangling ones included: reading them says what is wrong rather than skipping them unsaid.
        files = sorted(
            p for p in sub.iterdir() if (p.is_file() or p.is_symlink()) and not p.name.startswith(".")
        )
        order = list(range(len(files)))
        rng.shuffle(order)
        imported: dict[int, ImageEntry] = {}
        for i, path in enumerate(files):
            try:
                data = imageio.read_file_bytes(path)  # stat first: a FIFO or /dev/zero link
                imported[i] = project.add_image(data, f"{state}_{path.name}", label, "eval")
            except (imageio.ImageError, OSError) as err:
                problems.append(str(err))
        # D_opt is drawn among the images that made it in, so a bad file does not leave D_opt short.
        for i in [i for i in order if i in imported][:opt_per_state]:
            imported[i].split = "opt"
    return problems


def _image_folder_states(project: Project, folder: Path) -> list[tuple[int, str, Path]]:
    """(label, state, sub-folder) for both states; ProjectError when the folder or a sub-folder is missing."""
    if not folder.is_dir():
        raise ProjectError(f"{folder}: no such folder to import images from")
    out = []
    pairs = (
        list(enumerate(project.states))
        if project.more_states
        else [(1, project.positive), (-1, project.negative)]
    )
    for label, state in pairs:
        sub = folder / state
        if not sub.is_dir():
            here = (
                ", ".join(repr(s) for s in project.states)
                if project.more_states
                else f"{project.positive!r} and {project.negative!r}"
            )
            raise ProjectError(
                f"{folder}: no sub-folder {state!r}; images are imported from <folder>/<state name>/ (here {here})"
            )
        out.append((label, state, sub))
    return out
