"""The labelling view's edits: a current-image cursor, one-key labels, a range from the cursor, undo, auto split.

Plain functions over AppState (no viser), like studio.app.actions, so they are tested without a browser. Every edit
is written to disk before it returns (actions.persist) and pushes one undo step: a step is the list of
(file, label, split) the edit overwrote, so undoing a bulk edit restores every image it touched at once.
"""

from __future__ import annotations

import random
from dataclasses import dataclass, field

from studio.app.actions import persist, require
from studio.app.state import AppState
from studio.project import ImageEntry, ProjectError

UNDO_DEPTH = 200


@dataclass
class LabelView:
    """Where the user is in the labelling view (shared by every browser tab, like the gallery page)."""

    cursor: int = 0
    anchor: int | None = None  # one end of the range; the cursor is the other
    undo: list[list[tuple[str, int | None, str]]] = field(default_factory=list)


def view(state: AppState) -> LabelView:
    if state.label_view is None:
        state.label_view = LabelView()
    v = state.label_view
    n = len(require(state).images)
    v.cursor = min(max(v.cursor, 0), max(n - 1, 0))
    if v.anchor is not None and v.anchor >= n:
        v.anchor = None
    return v


def current(state: AppState) -> ImageEntry | None:
    images = require(state).images
    return images[view(state).cursor] if images else None


def move(state: AppState, step: int) -> ImageEntry | None:
    """The cursor `step` images on (negative: back), stopping at the ends."""
    v = view(state)
    v.cursor = min(max(v.cursor + step, 0), max(len(require(state).images) - 1, 0))
    return current(state)


def go_to(state: AppState, file: str) -> ImageEntry:
    """Put the cursor on one image (a wrong image in Results, a suggestion)."""
    images = require(state).images
    for i, e in enumerate(images):
        if e.file == file:
            view(state).cursor = i
            return e
    raise ProjectError(f"no image {file!r} in the project (deleted meanwhile?)")


def next_unlabelled(state: AppState) -> ImageEntry | None:
    """The cursor on the next unlabelled image after it (wrapping round); None when every image has a label."""
    images = require(state).images
    v = view(state)
    for k in range(1, len(images) + 1):
        i = (v.cursor + k) % len(images)
        if images[i].label is None:
            v.cursor = i
            return images[i]
    return None


def selection(state: AppState) -> list[ImageEntry]:
    """The images from the anchor to the cursor, both included; just the current image without an anchor."""
    images = require(state).images
    v = view(state)
    if not images:
        return []
    if v.anchor is None:
        return [images[v.cursor]]
    lo, hi = sorted((v.anchor, v.cursor))
    return images[lo : hi + 1]


def mark(state: AppState) -> int:
    """Set (or clear, when it is already here) the range's anchor at the cursor; the range's size."""
    v = view(state)
    v.anchor = None if v.anchor == v.cursor else v.cursor
    return len(selection(state))


def _apply(state: AppState, entries: list[ImageEntry], label=..., split: str | None = None) -> int:
    project = require(state)
    before = [(e.file, e.label, e.split) for e in entries]
    for e in entries:
        if label is not ...:
            project.set_label(e.file, label)
        if split is not None:
            project.set_split(e.file, split)
    persist(project, settings=False)
    v = view(state)
    v.undo.append(before)
    del v.undo[:-UNDO_DEPTH]
    return len(entries)


def label_current(state: AppState, label: int | None, advance: bool = True) -> ImageEntry | None:
    """Label the image under the cursor and move on to the next one (the one-key loop)."""
    entry = current(state)
    if entry is None:
        raise ProjectError("no images to label yet: add some first")
    _apply(state, [entry], label=label)
    if advance:
        move(state, 1)
    return entry


def switch_split(state: AppState) -> str:
    """D_opt ↔ D_eval for the image under the cursor; the new split."""
    entry = current(state)
    if entry is None:
        raise ProjectError("no images yet")
    new = "eval" if entry.split == "opt" else "opt"
    _apply(state, [entry], split=new)
    return new


def label_selection(state: AppState, label: int | None) -> int:
    """Label every image of the range at once (one undo step); the range is cleared."""
    n = _apply(state, selection(state), label=label)
    view(state).anchor = None
    return n


def split_selection(state: AppState, split: str) -> int:
    if split not in ("opt", "eval"):
        raise ProjectError(f"split must be opt or eval, got {split!r}")
    n = _apply(state, selection(state), split=split)
    view(state).anchor = None
    return n


def undo(state: AppState) -> list[str]:
    """Put back what the last edit of this view overwrote; the files restored ([] when there is nothing)."""
    v = view(state)
    project = require(state)
    known = {e.file for e in project.images}
    while v.undo:
        step = [item for item in v.undo.pop() if item[0] in known]  # a deleted image has nothing to restore
        if not step:
            continue
        for file, label, split in step:
            project.set_label(file, label)
            project.set_split(file, split)
        persist(project, settings=False)
        go_to(state, step[0][0])
        return [file for file, _, _ in step]
    return []


def auto_split(state: AppState, per_state: int, seed: int | None = None) -> dict[str, int]:
    """`per_state` labelled images of each state to D_opt, drawn with the project's seed, the rest to D_eval — as
    `studio new --opt-per-state` does. Unlabelled images keep their split. One undo step; the counts moved."""
    project = require(state)
    if per_state < 1:
        raise ProjectError(f"images per state in D_opt must be at least 1, got {per_state}")
    rng = random.Random(int(project.settings.get("seed", 0)) if seed is None else seed)
    touched, out = [], {}
    for label, name in ((1, project.positive), (-1, project.negative)):
        group = sorted((e for e in project.images if e.label == label), key=lambda e: e.file)
        rng.shuffle(group)
        if len(group) <= per_state:
            raise ProjectError(
                f"only {len(group)} {name} image(s) are labelled: D_opt needs {per_state} and D_eval at least one"
            )
        touched += group
        out[name] = per_state
    before = [(e.file, e.label, e.split) for e in touched]
    chosen = set()
    for label in (1, -1):
        chosen |= {e.file for e in [e for e in touched if e.label == label][:per_state]}
    for e in touched:
        project.set_split(e.file, "opt" if e.file in chosen else "eval")
    persist(project, settings=False)
    v = view(state)
    v.undo.append(before)
    return out
