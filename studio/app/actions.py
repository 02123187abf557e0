"""The edits a user makes in the app, as plain functions over AppState: no viser, so they are tested directly.

Every edit is written to disk before the function returns (atomically, under the project's lock), so a kill at any
moment loses at most the edit in flight. Deleting an image moves it into `.trash/`; the trash is emptied only by
`empty_trash` (the lead's `Project.save`), so a deletion can be undone until then.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from studio import imageio
from studio.app import safe
from studio.app.home import studio_home
from studio.app.state import GALLERY_FILTERS, AppState, DeletedImage, TemplateDraft, Thumb
from studio.project import (
    PROJECT_FILE,
    TRASH_DIR,
    ImageEntry,
    Project,
    ProjectError,
    create_project,
    load_project,
    paper_templates,
)
from studio.prompts import Prompt, TemplateError, expand

THUMB_SIZE = 144  # px on the longer side


# --- opening ----------------------------------------------------------------------------------------------------


def open_project(state: AppState, arg: str | os.PathLike, origin: str = "opened") -> Project:
    """Load a project into the app; ProjectError leaves the current one open."""
    project = load_project(arg, data_roots=[*state.data_roots, studio_home()])  # links: as typed paths
    _set_project(state, project, f"{origin} {project.root}")
    return project


def readable(state: AppState, path: str | os.PathLike, what: str = "file") -> Path:
    """A path typed in the app, resolved, when it lies where this server may read (studio.app.safe); else
    ProjectError. The project given to `studio serve` itself is trusted; what a browser types is not."""
    project = state.project
    roots = safe.allowed_roots(project.root if project is not None else None, state.data_roots)
    return safe.check_path(path, roots, what)


def open_folder(state: AppState, typed: str) -> Project:
    """Open the project in a folder typed in the app (a bare name: under projects/), if the server may read it."""
    from studio.project import resolve_project

    typed = typed.strip()
    if not typed:
        raise ProjectError("type the folder of a project first")
    return open_project(state, readable(state, resolve_project(typed), "project folder"))


def open_scratch(state: AppState) -> Project:
    """`studio serve` with no project: the one scratch project in the user's data folder, kept between runs."""
    root = studio_home() / "untitled"
    if (root / PROJECT_FILE).exists():
        project = load_project(root)
    else:
        project = create_project(root, name="untitled")
    _set_project(
        state,
        project,
        f"scratch project in {root} (kept between runs; create or open a named project in the Project tab)",
    )
    return project


def new_project(
    state: AppState,
    where: str,
    *,
    positive: str,
    negative: str,
    template: str | None,
    model: str,
) -> Project:
    """Create a project: a bare name goes under projects/, anything with a slash is a folder path."""
    from studio.project import resolve_project

    where = where.strip()
    if not where:
        raise ProjectError("give the new project a name (it goes under projects/) or a folder path")
    positive, negative = positive.strip(), negative.strip()
    if not positive or not negative:
        raise ProjectError("both state names are needed, e.g. open and closed")
    root = readable(state, resolve_project(where), "new project folder")
    project = create_project(root, positive=positive, negative=negative, template=template, model=model)
    _set_project(state, project, f"created {project.root}")
    return project


def template_states(template: str) -> tuple[str, str]:
    """The state names the paper used with a template set, to prefill the new-project form."""
    sets = paper_templates()
    t = sets.get(template) if isinstance(template, str) else None
    if t is None:
        raise ProjectError(f"no template set {str(template)[:80]!r}; the sets are: {', '.join(sorted(sets))}")
    return t["positive"], t["negative"]


def whole_number(value: object, name: str, minimum: int | None = None) -> int:
    """`value` as an int when it is a finite whole number (at least `minimum`); ProjectError naming `name` else."""
    ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
    if not ok or float(value) != int(value) or (minimum is not None and value < minimum):
        least = "" if minimum is None else f" of at least {minimum}"
        raise ProjectError(f"{name} must be a whole number{least}, not {str(value)[:40]}")
    return int(value)


def _set_project(state: AppState, project: Project, origin: str) -> None:
    state.project = project
    state.origin = origin
    state.deleted = []
    state.thumbs, state.hashes = {}, {}
    state.gallery.page = 0
    state.drafts = {kind: TemplateDraft("\n".join(project.templates(kind))) for kind in ("vqa", "itr")}
    state.work_model = None
    state.label_views = {}
    state.recent_labels, state.overwrites = {}, []


def work_model(state: AppState) -> str:
    """The model the scoring, tuning, results and export tabs use: the one chosen there, else the project's."""
    return state.work_model or require(state).model


def choose_work_model(state: AppState, spec: str) -> str:
    """Pick the model those tabs work with (the project's default model is left as it is)."""
    spec = spec.strip()
    if not spec:
        raise ProjectError("choose a model")
    state.work_model = None if spec == require(state).model else allowed_model(state, spec)
    return spec


def allowed_model(state: AppState, spec: str) -> str:
    """`spec` when the app may load it: a listed spec, or one whose files lie where a typed path may point
    (studio.app.safe.check_model_spec); ProjectError otherwise. Checked before anything reads the spec's files."""
    project = state.project
    roots = safe.allowed_roots(project.root if project is not None else None, state.data_roots)
    return safe.check_model_spec(spec, _listed_specs(), roots)


def _listed_specs() -> list[str]:
    """The specs `studio models` lists (the Model tab's catalogue), without loading any model library."""
    try:
        from studio.models import catalogue
    except ImportError:  # the models package is not installed: only the tiny models are known
        return ["tiny:itr", "tiny:vqa"]
    return [known.spec for known in catalogue()]


def require(state: AppState) -> Project:
    if state.project is None:
        raise ProjectError("no project is open")
    return state.project


# --- saving -----------------------------------------------------------------------------------------------------


def persist(project: Project, *, settings: bool = True, labels: bool = True) -> None:
    """Write the project's files atomically under its lock, keeping `.trash/` (deletions stay restorable).

    Both files are written whatever the flags say (they cost microseconds); the flags say what the caller changed.
    """
    del settings, labels
    project.save(empty_trash=False)


# --- images -----------------------------------------------------------------------------------------------------


def thumb(state: AppState, file: str) -> Thumb:
    """The gallery's small copy of an image, decoded once per session."""
    t = state.thumbs.get(file)
    if t is None:
        project = require(state)
        rgb = imageio.read_image(project.images_dir / file)
        t = Thumb(_shrink(rgb), imageio.content_hash(rgb))
        state.thumbs[file] = t
        state.hashes.setdefault(t.content_hash, file)
    return t


def thumb_uri(state: AppState, file: str) -> str:
    """The thumbnail as a JPEG data URI, encoded once per picture: a label key redraws the grid and the Label
    tab's strip, and re-encoding their every tile was most of a key's server time."""
    from studio.app.grid import data_uri

    t = thumb(state, file)
    if t.uri is None:
        t.uri = data_uri(t.rgb)
    return t.uri


def _shrink(rgb: np.ndarray) -> np.ndarray:
    import cv2

    h, w = rgb.shape[:2]
    scale = THUMB_SIZE / max(h, w)
    if scale >= 1:
        return rgb
    return cv2.resize(rgb, (max(1, round(w * scale)), max(1, round(h * scale))), interpolation=cv2.INTER_AREA)


def _forget_thumb(state: AppState, file: str) -> None:
    t = state.thumbs.pop(file, None)
    if t is not None and state.hashes.get(t.content_hash) == file:
        del state.hashes[t.content_hash]


def set_label(state: AppState, file: str, label: int | None) -> None:
    """Label one image; D_opt keeps N per state (studio.app.balance)."""
    from studio.app import balance  # balance is a leaf; imported here to keep actions' imports plain

    project = require(state)
    project.set_label(file, label)
    balance.rebalance(project)
    persist(project)


def set_split(state: AppState, file: str, split: str) -> None:
    """Put one image in a split the user chose: pinned there (studio.app.balance)."""
    from studio.app import balance

    project = require(state)
    project.set_split(file, split)
    balance.pin(project, [file])
    persist(project)


def delete_image(state: AppState, file: str) -> str:
    """Move the image into .trash/ and drop it from labels.json; `restore_last` brings it back with its label."""
    return delete_images(state, [file])[0]


def delete_images(state: AppState, files: list[str]) -> list[str]:
    """Move images into .trash/ with one save (ProjectError, nothing moved, when one is not in the project)."""
    project = require(state)
    entries = [project.find(file) for file in files]  # every one found before any moves
    for entry in entries:
        project.remove_image(entry.file)
        state.deleted.append(
            DeletedImage(
                ImageEntry(entry.file, entry.label, entry.split), project.root / TRASH_DIR / entry.file
            )
        )
        _forget_thumb(state, entry.file)
    if entries:
        persist(project, settings=False)
    return [e.file for e in entries]


def restore_files(state: AppState, files: list[str]) -> list[str]:
    """Bring these deleted images back from .trash/ with their labels (an undo of a delete); the files restored —
    one whose trash copy is gone, or whose name a new image took, is left out."""
    project = require(state)
    back = []
    for file in files:
        for k in range(len(state.deleted) - 1, -1, -1):
            item = state.deleted[k]
            if item.entry.file == file:
                del state.deleted[k]
                if project.restore_image(
                    ImageEntry(file, item.entry.label, item.entry.split), item.trash_path
                ):
                    back.append(file)
                break
    if back:
        persist(project, settings=False)
    return back


def restore_last(state: AppState) -> str | None:
    """Undo the most recent deletion of this session; returns the file name (None when nothing is left to undo)."""
    project = require(state)
    while state.deleted:
        item = state.deleted.pop()
        if not project.restore_image(item.entry, item.trash_path):
            continue  # emptied by hand, or a new image took the name: nothing safe to restore
        persist(project, settings=False)  # the file moves back only if the save goes through
        return item.entry.file
    return None


def empty_trash(state: AppState) -> int:
    """Make this session's deletions final (the project's own save); returns how many files were destroyed."""
    project = require(state)
    trash = project.root / TRASH_DIR
    n = sum(1 for p in trash.iterdir() if p.is_file()) if trash.is_dir() else 0
    project.save()
    state.deleted = []
    return n


def trash_count(project: Project) -> int:
    trash = project.root / TRASH_DIR
    return sum(1 for p in trash.iterdir() if p.is_file()) if trash.is_dir() else 0


def visible_images(state: AppState) -> tuple[list[ImageEntry], int, int]:
    """The gallery page: (entries on this page, total matching the filter, number of pages)."""
    project = require(state)
    view = state.gallery
    f = view.filter if view.filter in GALLERY_FILTERS else "all"
    first, second = (0, 1) if project.more_states else (1, -1)  # K states: positive / negative = states 1, 2
    wanted = {
        "all": lambda e: True,
        "unlabelled": lambda e: e.label is None,
        "positive": lambda e: e.label == first,
        "negative": lambda e: e.label == second,
        "opt": lambda e: e.split == "opt",
        "eval": lambda e: e.split == "eval",
    }[f]
    matching = [e for e in project.images if wanted(e)]
    pages = max(1, -(-len(matching) // view.page_size))
    view.page = min(max(view.page, 0), pages - 1)
    start = view.page * view.page_size
    return matching[start : start + view.page_size], len(matching), pages


# --- prompts ----------------------------------------------------------------------------------------------------


def template_lines(text: str) -> list[str]:
    """One template per line; blank lines are kept in place so "template N" in an error is line N of the box."""
    return text.split("\n")


@dataclass
class PreparedTemplates:
    """A template box's text, expanded without the app lock (`prepare_templates`), ready to commit."""

    project: Project
    kind: str
    text: str
    extras: tuple[tuple[str, int], ...]
    prompts: list[Prompt] | None
    error: str | None


def _k(project: Project) -> list[str] | None:
    """The states a template's bracket names (K > 2), as Project.prompts expands them; None: binary, as ever."""
    return project.states if project.more_states else None


def prepare_templates(state: AppState, kind: str, text: str) -> PreparedTemplates:
    """Expand the box's text — the slow part for a large template set — WITHOUT the app lock; saves nothing."""
    project = require(state)
    extras = tuple(project.extras(kind))
    try:
        return PreparedTemplates(
            project, kind, text, extras, expand(template_lines(text), list(extras), _k(project)), None
        )
    except TemplateError as err:
        return PreparedTemplates(project, kind, text, extras, None, str(err))


def commit_templates(
    state: AppState, prepared: PreparedTemplates
) -> tuple[list[Prompt] | None, TemplateDraft]:
    """Save the expanded text when it expanded (under the app lock); keep it as a draft with its error otherwise.
    ProjectError when another project was opened meanwhile (nothing is saved into the new one)."""
    project = require(state)
    if project is not prepared.project:
        raise ProjectError("another project was opened while the templates were checked; nothing was saved")
    kind, text = prepared.kind, prepared.text
    if (
        tuple(project.extras(kind)) != prepared.extras
    ):  # an extra was added meanwhile: check against it (rare)
        prepared = prepare_templates(state, kind, text)
    draft = TemplateDraft(text, checked_with=prepared.extras, prompts=prepared.prompts)
    state.drafts[kind] = draft
    if prepared.prompts is None:
        draft.error, draft.saved = prepared.error, False
        return None, draft
    lines = template_lines(text)
    kept = [line.strip() for line in lines if line.strip()]
    if kept != project.templates(kind):
        project.templates(kind)[:] = kept
        persist(project, labels=False)
    draft.saved = True
    return prepared.prompts, draft


def edit_templates(state: AppState, kind: str, text: str) -> tuple[list[Prompt] | None, TemplateDraft]:
    """Take the box's text; save it when it expands, otherwise keep it as a draft with the error where it is."""
    return commit_templates(state, prepare_templates(state, kind, text))


def preview(state: AppState, kind: str) -> tuple[list[Prompt] | None, TemplateDraft]:
    """The prompts the current draft expands to, without saving anything (reused while the extras are the same)."""
    project = require(state)
    draft = state.drafts.get(kind) or TemplateDraft("\n".join(project.templates(kind)))
    extras = tuple(project.extras(kind))
    if draft.checked_with == extras:
        return draft.prompts, draft
    try:
        prompts = expand(template_lines(draft.text), list(extras), _k(project))
    except TemplateError as err:
        draft.error, draft.prompts = str(err), None
    else:
        draft.error, draft.prompts = None, prompts
    draft.checked_with = extras
    return draft.prompts, draft


def add_extra(state: AppState, kind: str, text: str, polarity: int) -> None:
    """Add one single prompt; TemplateError (nothing changes) when it is empty or clashes with a prompt."""
    project = require(state)
    text = " ".join(text.split())
    if not text:
        raise TemplateError("the extra prompt is empty")
    if polarity not in (1, -1):
        raise TemplateError(f"polarity must be +1 or -1, not {polarity!r}")
    extras = project.extras(kind)
    if any(t == text for t, _ in extras):
        raise TemplateError(f"the extra prompt {text!r} is already there")
    expand(project.templates(kind), [*extras, (text, polarity)], _k(project))  # raises on a polarity clash
    extras.append((text, polarity))
    persist(project, labels=False)


def remove_extra(state: AppState, kind: str, index: int) -> None:
    project = require(state)
    extras = project.extras(kind)
    if not 0 <= index < len(extras):
        raise ProjectError(f"no extra prompt number {index + 1}")
    del extras[index]
    persist(project, labels=False)


def rename_states(state: AppState, positive: str, negative: str) -> None:
    """Change the two state names (labels are stored as positive / negative, so no label moves)."""
    project = require(state)
    positive, negative = positive.strip(), negative.strip()
    if not positive or not negative:
        raise ProjectError("both state names are needed")
    if positive == negative:
        raise ProjectError("the two states must differ")
    project.positive, project.negative = positive, negative
    persist(project, labels=False)


# --- model ------------------------------------------------------------------------------------------------------


def set_model(state: AppState, spec: str) -> None:
    project = require(state)
    if spec != project.model:
        allowed_model(state, spec)
    project.model = spec
    persist(project, labels=False)
