"""The app's state, held once on the server and shared by every browser tab: plain data, no viser.

Every tab shows the same project and the same gallery filter, so two tabs never disagree about what is on disk;
what is one person's (the labelling cursor, the selection, undo and redo) is kept per browser tab in
`label_views`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from studio.app.jobs import Jobs
from studio.project import ImageEntry, Project

GALLERY_FILTERS = ("all", "unlabelled", "positive", "negative", "opt", "eval")


@dataclass
class DeletedImage:
    """An image moved into <project>/.trash/ this session, with the label and split it had, so it can come back."""

    entry: ImageEntry
    trash_path: Path


@dataclass
class Thumb:
    """A small copy of an image for the gallery, and the identity of its pixels (to spot the same photo twice)."""

    rgb: np.ndarray  # H×W×3 uint8, at most THUMB_SIZE on its longer side
    content_hash: str
    #: its JPEG data URI, made the first time a grid or the Label tab's strip shows it (actions.thumb_uri)
    uri: str | None = field(default=None, repr=False, compare=False)


@dataclass
class UploadReport:
    """What one upload did: the images added (file names in images/) and the files or members refused, with why."""

    source: str
    added: list[str] = field(default_factory=list)
    refused: list[str] = field(default_factory=list)
    #: Set when the whole file was refused (nothing was added).
    error: str | None = None
    #: split → how many of the added images went there by default (none said where: upload_actions.default_split)
    placed: dict[str, int] = field(default_factory=dict)


@dataclass
class TemplateDraft:
    """The text in a template box: saved to the project only when it expands; the error otherwise, text kept."""

    text: str
    error: str | None = None
    saved: bool = True
    #: The extras the text was last expanded with, and what it gave (None: not yet), so a preview under the app
    #: lock does not expand it again.
    checked_with: tuple[tuple[str, int], ...] | None = None
    prompts: list[Any] | None = None


@dataclass
class GalleryView:
    filter: str = "all"
    page: int = 0
    page_size: int = 8


@dataclass
class AppState:
    project: Project | None = None
    #: How the project came to be open, said plainly in the UI (e.g. "opened", "created", "scratch project in ...").
    origin: str = ""
    gallery: GalleryView = field(default_factory=GalleryView)
    deleted: list[DeletedImage] = field(default_factory=list)
    thumbs: dict[str, Thumb] = field(default_factory=dict)
    #: content hash → file, of the images with a thumb: an upload's duplicate check without a pass over them all
    hashes: dict[str, str] = field(default_factory=dict)
    drafts: dict[str, TemplateDraft] = field(default_factory=dict)
    #: Why the project's model cannot run here, and what to do (None when it can, or when unknown).
    model_problem: str | None = None
    #: The model the Scores, Tuning, Results and Export tabs work with (None: the project's own model).
    work_model: str | None = None
    #: Background work (scoring, tuning, evaluating, exporting), one job per slot.
    jobs: Jobs = field(default_factory=Jobs)
    #: Folders given by `studio serve --data-root`: a path typed in the app may point into them (studio.app.safe).
    data_roots: list[Path] = field(default_factory=list)
    #: The GA run shown in the Tuning tab (studio.app.tuning_live.LiveRun), running or finished; None before any.
    live: Any = None
    #: The latest evaluated run (studio.app.model_work.Results) the grid takes p and verdicts from; None before.
    results: Any = None
    #: Each browser tab's labelling view (studio.app.labelling_actions.LabelView: cursor, selection, undo/redo),
    #: by viser client id (None: a caller without a browser).
    label_views: dict[Any, Any] = field(default_factory=dict)
    #: file → (who, monotonic time, label) of the latest label a browser tab gave (studio.app.labelling_actions:
    #: a label another tab set in the last minute is shown as such, and overwriting it is said to both tabs).
    recent_labels: dict[str, tuple[Any, float, int | None]] = field(default_factory=dict)
    #: Overwrites of another tab's recent label not yet told: (file, by, of, their label, new label).
    overwrites: list[tuple[str, Any, Any, int | None, int | None]] = field(default_factory=list)
