"""A recognition project is a folder: `project.json` (states, templates, model, settings), `images/`, and
`labels.json` (each image's label and its opt/eval split).

Labels live apart from the project file so that labelling — the most frequent edit — never rewrites the templates,
and neither file depends on any model: the same labelled images can be tuned with any of the paper's four models,
and the model's kind decides which template set is used.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import random
import shutil
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from studio import imageio
from studio.atomic import write_bytes_atomic, write_text_atomic
from studio.prompts import Prompt, TemplateError, expand

PROJECT_FILE = "project.json"
LABELS_FILE = "labels.json"
IMAGES_DIR = "images"
TRASH_DIR = ".trash"
FORMAT = "state-studio-project"
VERSION = 1
SPLITS = ("opt", "eval")
KINDS = ("vqa", "itr")

#: The ImageBind counterpart, which the paper's robot used (../shared/MODELS.md).
DEFAULT_MODEL = "openclip:ViT-H-14/laion2b_s32b_b79k"

DEFAULT_SETTINGS: dict[str, Any] = {
    "n_rand": 5,  # RGB-shifted copies per image
    "max_shift": 0.1,  # RGBShift range on the 0..1 scale
    # the model's resize once, then the copies (studio.augment.ORDERS); "shift-then-resize" is the paper's order
    "augment_order": "resize-then-shift",
    "opt_per_state": 10,  # images per state in D_opt, as in the paper
    "seed": 0,
}


class ProjectError(ValueError):
    """A project folder or file that cannot be used; the message names the field and how to fix it."""


class ProjectChangedError(ProjectError):
    """Another program saved the project after this copy read it; saving now would throw its change away."""


def repo_projects_dir() -> Path:
    """Where bare project names are looked up: $STUDIO_PROJECTS, else the twelve projects a wheel ships inside the
    package (studio/projects/, see setup.py), else `projects/` of the checkout."""
    env = os.environ.get("STUDIO_PROJECTS")
    if env:
        return Path(env)
    here = Path(__file__).resolve().parent
    shipped = here / "projects"
    return shipped if shipped.is_dir() else here.parent / "projects"


def resolve_project(arg: str | os.PathLike) -> Path:
    """A path is a path; a bare name (no separator) that is not a folder here is looked up under `projects/`."""
    path = Path(arg)
    if path.exists() or os.sep in str(arg) or str(arg).startswith("."):
        return path
    return repo_projects_dir() / str(arg)


@dataclass
class ImageEntry:
    file: str  # relative to <project>/images
    label: int | None = None  # +1 positive, -1 negative, None unlabelled
    split: str = "opt"  # "opt" or "eval"


@dataclass
class Project:
    root: Path
    name: str
    positive: str
    negative: str
    vqa_templates: list[str] = field(default_factory=list)
    itr_templates: list[str] = field(default_factory=list)
    extra_vqa: list[tuple[str, int]] = field(default_factory=list)
    extra_itr: list[tuple[str, int]] = field(default_factory=list)
    model: str = DEFAULT_MODEL
    settings: dict[str, Any] = field(default_factory=lambda: dict(DEFAULT_SETTINGS))
    images: list[ImageEntry] = field(default_factory=list)
    #: Images left out on load (missing, corrupt, not an image), with why. Their labels are kept and written back.
    problems: list[tuple[ImageEntry, str]] = field(default_factory=list)
    #: Files an import left out, one line each (not saved: the files never entered the project).
    import_problems: list[str] = field(default_factory=list)
    #: What the two files on disk were when this copy last read or wrote them (see `save`).
    disk_stamp: tuple | None = field(default=None, repr=False, compare=False)

    # -- prompts --------------------------------------------------------------------------------------------
    def templates(self, kind: str) -> list[str]:
        _check_kind(kind)
        return self.vqa_templates if kind == "vqa" else self.itr_templates

    def extras(self, kind: str) -> list[tuple[str, int]]:
        _check_kind(kind)
        return self.extra_vqa if kind == "vqa" else self.extra_itr

    def prompts(self, kind: str) -> list[Prompt]:
        """The expanded prompts for a model of this kind; TemplateError says which set and which template is wrong."""
        try:
            return expand(self.templates(kind), self.extras(kind))
        except TemplateError as err:  # two sets per project: say which one the command or the model used
            raise TemplateError(f"project {self.name!r}, {kind.upper()} templates: {err}") from None

    # -- images ---------------------------------------------------------------------------------------------
    @property
    def images_dir(self) -> Path:
        return self.root / IMAGES_DIR

    def image_path(self, entry: ImageEntry) -> Path:
        return self.images_dir / entry.file

    def labelled(self, split: str | None = None) -> list[ImageEntry]:
        return [e for e in self.images if e.label is not None and (split is None or e.split == split)]

    def find(self, file: str) -> ImageEntry:
        for e in self.images:
            if e.file == file:
                return e
        raise ProjectError(f"no image {file!r} in project {self.name!r}")

    def state_name(self, label: int | None) -> str:
        return {1: self.positive, -1: self.negative, None: "unlabelled"}[label]

    def counts(self) -> dict[str, dict[str, int]]:
        """Images per split and label: {"opt": {"positive": n, "negative": n, "unlabelled": n}, "eval": {...}}."""
        out = {s: {"positive": 0, "negative": 0, "unlabelled": 0} for s in SPLITS}
        for e in self.images:
            key = {1: "positive", -1: "negative", None: "unlabelled"}[e.label]
            out[e.split][key] += 1
        return out

    def balance_warning(self) -> str | None:
        """The paper assumes D_opt holds as many images of each state; say so plainly when it does not."""
        c = self.counts()["opt"]
        if c["positive"] != c["negative"]:
            return (
                f"D_opt is unbalanced: {c['positive']} {self.positive} vs {c['negative']} {self.negative}; "
                "the objective assumes equal numbers of each state"
            )
        return None

    def add_image(
        self, data: bytes, name: str, label: int | None = None, split: str = "opt", *, decoded: bool = False
    ) -> ImageEntry:
        """Validate and store one uploaded image; ImageError if it is not a usable image. Nothing else changes.
        `decoded=True`: the caller has just decoded `data` itself (the app does, outside its lock)."""
        if not decoded:
            imageio.decode_image(data, name=name)  # refuses corrupt, non-image and oversized data
        safe = _safe_file_name(name)
        target = self.images_dir / safe
        stem, suffix = os.path.splitext(safe)
        n = 1
        while target.exists() or any(e.file == target.name for e in self.images):
            if target.exists() and target.read_bytes() == data:
                existing = [e for e in self.images if e.file == target.name]
                if existing:
                    return existing[0]
                break
            target = self.images_dir / f"{stem}-{n}{suffix}"
            n += 1
        write_bytes_atomic(target, data)
        entry = ImageEntry(target.name, _check_label(label, target.name), _check_split(split, target.name))
        self.images.append(entry)
        return entry

    def remove_image(self, file: str) -> None:
        """Move the image aside into .trash/ (restorable) and forget its label."""
        entry = self.find(file)
        src = self.image_path(entry)
        if src.exists():
            trash = self.root / TRASH_DIR
            trash.mkdir(exist_ok=True)
            target = trash / entry.file
            if target.exists():  # an earlier deletion of this name: keep it, renamed, until emptied
                stem, suffix = os.path.splitext(entry.file)
                n = 1
                while (trash / f"{stem}~{n}{suffix}").exists():
                    n += 1
                os.replace(target, trash / f"{stem}~{n}{suffix}")
            os.replace(src, target)
        self.images.remove(entry)

    def set_label(self, file: str, label: int | None) -> None:
        self.find(file).label = _check_label(label, file)

    def set_split(self, file: str, split: str) -> None:
        self.find(file).split = _check_split(split, file)

    # -- saving ---------------------------------------------------------------------------------------------
    def to_json(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "version": VERSION,
            "name": self.name,
            "states": {"positive": self.positive, "negative": self.negative},
            "templates": {"vqa": list(self.vqa_templates), "itr": list(self.itr_templates)},
            "extra_prompts": {
                "vqa": [{"text": t, "polarity": p} for t, p in self.extra_vqa],
                "itr": [{"text": t, "polarity": p} for t, p in self.extra_itr],
            },
            "model": self.model,
            "settings": dict(self.settings),
        }

    def labels_json(self) -> dict[str, Any]:
        entries = list(self.images) + [e for e, _ in self.problems]
        return {
            "version": VERSION,
            "images": [
                {
                    "file": e.file,
                    "label": {1: "positive", -1: "negative", None: None}[e.label],
                    "split": e.split,
                }
                for e in entries
            ],
        }

    def save(self, *, empty_trash: bool = True) -> None:
        """Write both files atomically, one writer at a time; then (by default) empty the trash: deletes become final.

        The app saves on every edit with `empty_trash=False`, so a deleted image stays restorable until the user says.
        """
        self.root.mkdir(parents=True, exist_ok=True)
        self.images_dir.mkdir(exist_ok=True)
        with self.lock():
            if self.disk_stamp is not None and _disk_stamp(self.root) != self.disk_stamp:
                # Another program (a second studio, an editor) saved since we read: writing now would silently
                # throw its change away. Refuse; the caller reloads and redoes its one edit.
                raise ProjectChangedError(
                    f"{self.root}: the project changed on disk since it was opened (another studio or an editor?); "
                    "this edit was not saved — reopen the project and make it again"
                )
            write_text_atomic(
                self.root / PROJECT_FILE, json.dumps(self.to_json(), indent=2, ensure_ascii=False) + "\n"
            )
            write_text_atomic(self.root / LABELS_FILE, json.dumps(self.labels_json(), indent=1) + "\n")
            self.disk_stamp = _disk_stamp(self.root)
        if empty_trash:
            shutil.rmtree(self.root / TRASH_DIR, ignore_errors=True)

    @contextlib.contextmanager
    def lock(self) -> Iterator[None]:
        """An advisory lock on <project>/.lock so two processes (two app servers, a CLI) never interleave writes."""
        self.root.mkdir(parents=True, exist_ok=True)
        with open(self.root / ".lock", "a") as fh:
            fcntl.flock(fh, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(fh, fcntl.LOCK_UN)


def _disk_stamp(root: Path) -> tuple:
    """(inode, mtime, size) of both files: an atomic save always makes a new inode, so any save elsewhere shows."""
    out = []
    for name in (PROJECT_FILE, LABELS_FILE):
        try:
            st = os.stat(root / name)
            out.append((st.st_ino, st.st_mtime_ns, st.st_size))
        except FileNotFoundError:
            out.append(None)
    return tuple(out)


# --- validation helpers -----------------------------------------------------------------------------------------


def _check_kind(kind: str) -> None:
    if kind not in KINDS:
        raise ProjectError(f"unknown task kind {kind!r}: use 'vqa' or 'itr'")


def _check_label(label: Any, file: str) -> int | None:
    if label not in (1, -1, None):
        raise ProjectError(f"image {file!r}: label must be +1, -1 or None, not {label!r}")
    return label


def _check_split(split: Any, file: str) -> str:
    if split not in SPLITS:
        raise ProjectError(f"image {file!r}: split must be 'opt' or 'eval', not {split!r}")
    return split


#: Longest stored file name, in bytes: file systems stop at 255, and a zip's folders flattened into one name can exceed it.
MAX_NAME_BYTES = 120


def short_name(name: str, limit: int = MAX_NAME_BYTES) -> str:
    """`name` when it fits in `limit` bytes; else its start, a hash of the whole name (so two long names that
    share a start stay apart) and its suffix."""
    if len(name.encode("utf-8")) <= limit:
        return name
    stem, suffix = os.path.splitext(name)
    suffix = suffix if len(suffix) <= 8 else ""
    tag = "-" + hashlib.sha256(name.encode("utf-8")).hexdigest()[:10]
    room = limit - len(tag.encode()) - len(suffix.encode())
    return stem.encode("utf-8")[:room].decode("utf-8", "ignore") + tag + suffix


def _safe_file_name(name: str) -> str:
    """The base name only, in a safe alphabet and a length every file system takes: an upload can never write
    outside images/ nor fail on a long name."""
    base = os.path.basename(name.replace("\\", "/"))
    cleaned = "".join(c if c.isalnum() or c in "-_." else "_" for c in base).lstrip(".")
    if not cleaned:
        raise imageio.ImageError(f"{name!r}: not a usable file name")
    if not cleaned.lower().endswith(imageio.IMAGE_SUFFIXES):
        cleaned += ".png"
    return short_name(cleaned)


def _field(data: dict, key: str, kind: type | tuple[type, ...], where: str, hint: str) -> Any:
    if key not in data:
        raise ProjectError(f"{where}: missing field '{key}' — {hint}")
    value = data[key]
    if not isinstance(value, kind):
        names = kind.__name__ if isinstance(kind, type) else " or ".join(k.__name__ for k in kind)
        raise ProjectError(f"{where}: field '{key}' must be {names}, not {type(value).__name__} — {hint}")
    return value


def _string_list(data: dict, key: str, where: str) -> list[str]:
    value = _field(data, key, list, where, 'a list of template strings, e.g. ["Is the door [open, closed]?"]')
    for i, v in enumerate(value):
        if not isinstance(v, str):
            raise ProjectError(f"{where}: {key}[{i}] must be a string, not {type(v).__name__}")
    return list(value)


def _extras(data: dict, kind: str, where: str) -> list[tuple[str, int]]:
    items = data.get(kind, [])
    if not isinstance(items, list):
        raise ProjectError(
            f"{where}: extra_prompts.{kind} must be a list of {{'text': ..., 'polarity': 1 or -1}}"
        )
    out = []
    for i, item in enumerate(items):
        if (
            not isinstance(item, dict)
            or not isinstance(item.get("text"), str)
            or item.get("polarity") not in (1, -1)
        ):
            raise ProjectError(
                f"{where}: extra_prompts.{kind}[{i}] must be {{'text': a string, 'polarity': 1 or -1}}, not {item!r}"
            )
        out.append((item["text"], item["polarity"]))
    return out


def _parse_project_json(data: Any, where: str) -> dict[str, Any]:
    if not isinstance(data, dict):
        raise ProjectError(f"{where}: must hold a JSON object")
    if data.get("format") != FORMAT:
        raise ProjectError(
            f"{where}: field 'format' must be {FORMAT!r}; is this a State Studio project file?"
        )
    version = data.get("version")
    if version != VERSION:
        raise ProjectError(
            f"{where}: project version {version!r} is not supported (this studio reads {VERSION})"
        )
    states = _field(data, "states", dict, where, 'e.g. {"positive": "open", "negative": "closed"}')
    for key in ("positive", "negative"):
        if not isinstance(states.get(key), str) or not states[key].strip():
            raise ProjectError(f"{where}: states.{key} must be a non-empty state name, e.g. 'open'")
    if states["positive"].strip() == states["negative"].strip():
        raise ProjectError(f"{where}: the two states must differ (both are {states['positive']!r})")
    templates = _field(data, "templates", dict, where, 'e.g. {"vqa": [...], "itr": [...]}')
    extras = data.get("extra_prompts", {})
    if not isinstance(extras, dict):
        raise ProjectError(f"{where}: field 'extra_prompts' must be an object {{'vqa': [...], 'itr': [...]}}")
    settings = data.get("settings", {})
    if not isinstance(settings, dict):
        raise ProjectError(f"{where}: field 'settings' must be an object")
    model = data.get("model", DEFAULT_MODEL)
    if not isinstance(model, str) or not model:
        raise ProjectError(f"{where}: field 'model' must be a model spec string, e.g. {DEFAULT_MODEL!r}")
    merged = dict(DEFAULT_SETTINGS)
    merged.update(settings)
    for key in ("n_rand", "opt_per_state", "seed"):
        if not isinstance(merged[key], int) or isinstance(merged[key], bool) or merged[key] < 0:
            raise ProjectError(f"{where}: settings.{key} must be a non-negative integer, not {merged[key]!r}")
    if merged["n_rand"] < 1:
        raise ProjectError(f"{where}: settings.n_rand must be at least 1")
    if not isinstance(merged["max_shift"], (int, float)) or not 0 <= merged["max_shift"] <= 1:
        raise ProjectError(f"{where}: settings.max_shift must be a number in [0, 1]")
    if merged["augment_order"] not in ("shift-then-resize", "resize-then-shift"):
        raise ProjectError(
            f"{where}: settings.augment_order must be 'resize-then-shift' or 'shift-then-resize', "
            f"not {merged['augment_order']!r}"
        )
    return {
        "name": str(data.get("name") or ""),
        "positive": states["positive"].strip(),
        "negative": states["negative"].strip(),
        "vqa_templates": _string_list(templates, "vqa", f"{where}: templates"),
        "itr_templates": _string_list(templates, "itr", f"{where}: templates"),
        "extra_vqa": _extras(extras, "vqa", where),
        "extra_itr": _extras(extras, "itr", where),
        "model": model,
        "settings": merged,
    }


def _parse_labels(data: Any, where: str) -> list[ImageEntry]:
    if not isinstance(data, dict) or not isinstance(data.get("images"), list):
        raise ProjectError(f"{where}: must be an object with a list 'images'")
    out, seen = [], set()
    for i, item in enumerate(data["images"]):
        if not isinstance(item, dict) or not isinstance(item.get("file"), str):
            raise ProjectError(f"{where}: images[{i}] needs a 'file' string")
        file = item["file"]
        if file in seen:
            raise ProjectError(f"{where}: images[{i}]: {file!r} is listed twice")
        seen.add(file)
        if os.path.basename(file) != file or file.startswith("."):
            raise ProjectError(f"{where}: images[{i}]: {file!r} must be a plain file name inside images/")
        label_name = item.get("label")
        if label_name not in ("positive", "negative", None):
            raise ProjectError(f"{where}: images[{i}] ({file}): label must be 'positive', 'negative' or null")
        split = item.get("split", "opt")
        if split not in SPLITS:
            raise ProjectError(f"{where}: images[{i}] ({file}): split must be 'opt' or 'eval', not {split!r}")
        out.append(ImageEntry(file, {"positive": 1, "negative": -1, None: None}[label_name], split))
    return out


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as err:
        raise ProjectError(
            f"{path}: not valid JSON (line {err.lineno}, column {err.colno}: {err.msg})"
        ) from None
    except UnicodeDecodeError as err:
        raise ProjectError(f"{path}: not UTF-8 text (byte {err.start}); save it as UTF-8 JSON") from None
    except OSError as err:
        raise ProjectError(f"{path}: cannot be read ({err.strerror or err})") from None


def _remove_stale_temp_files(root: Path) -> None:
    """A writer killed between writing its temporary file and the rename leaves it behind. Holding the lock means
    no writer is alive now, so what is left is debris; if the lock is busy, a writer is at work and we leave it be."""
    stale = [p for name in (PROJECT_FILE, LABELS_FILE) for p in root.glob(f".{name}.*.tmp")]
    if not stale:
        return
    with open(root / ".lock", "a") as fh:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return
        try:
            for p in stale:
                p.unlink(missing_ok=True)
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def load_project(arg: str | os.PathLike, *, check_images: bool = True) -> Project:
    """Load and validate a project. Bad images are left out and listed in `problems`, never dropped from disk."""
    root = resolve_project(arg)
    pfile = root / PROJECT_FILE
    if not pfile.is_file():
        raise ProjectError(
            f"{root}: no {PROJECT_FILE} here; create a project with `studio new {root} --states open,closed`"
        )
    _remove_stale_temp_files(root)
    stamp = _disk_stamp(
        root
    )  # before reading: a save that lands mid-read then shows as a change, never hides
    fields = _parse_project_json(_read_json(pfile), str(pfile))
    project = Project(root=root, **fields, disk_stamp=stamp)
    if not project.name:
        project.name = root.name
    lfile = root / LABELS_FILE
    entries = _parse_labels(_read_json(lfile), str(lfile)) if lfile.exists() else []
    listed = {e.file for e in entries}
    if project.images_dir.is_dir():
        for path in sorted(project.images_dir.iterdir()):
            if path.is_file() and path.suffix.lower() in imageio.IMAGE_SUFFIXES and path.name not in listed:
                entries.append(ImageEntry(path.name))  # dropped in by hand: unlabelled until labelled
    for entry in entries:
        path = project.image_path(entry)
        if not path.is_file():
            project.problems.append((entry, f"{entry.file}: the file is missing from images/"))
            continue
        if check_images:
            try:
                imageio.read_image(path)
            except imageio.ImageError as err:
                project.problems.append((entry, str(err)))
                continue
        project.images.append(entry)
    return project


def paper_templates() -> dict[str, Any]:
    """The paper's twelve states and their template sets (studio/paper_templates.json)."""
    return json.loads((Path(__file__).with_name("paper_templates.json")).read_text(encoding="utf-8"))[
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
) -> Project:
    """Create a project folder; optionally import an ImageFolder (<folder>/<state name>/*.jpg) and split it.

    `opt_per_state` images of each state go to D_opt (the paper used 10), the rest to D_eval, drawn with `seed`.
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
        name=name or root.name,
        positive=positive,
        negative=negative,
        vqa_templates=vqa,
        itr_templates=itr,
        model=model,
        settings={**DEFAULT_SETTINGS, "opt_per_state": opt_per_state, "seed": seed},
    )
    if project.positive == project.negative:
        raise ProjectError("the two states must differ")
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
        files = sorted(p for p in sub.iterdir() if p.is_file() and not p.name.startswith("."))
        order = list(range(len(files)))
        rng.shuffle(order)
        imported: dict[int, ImageEntry] = {}
        for i, path in enumerate(files):
            try:
                imported[i] = project.add_image(path.read_bytes(), f"{state}_{path.name}", label, "eval")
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
    for label, state in ((1, project.positive), (-1, project.negative)):
        sub = folder / state
        if not sub.is_dir():
            raise ProjectError(
                f"{folder}: no sub-folder {state!r}; images are imported from <folder>/<state name>/ "
                f"(here {project.positive!r} and {project.negative!r})"
            )
        out.append((label, state, sub))
    return out


def split_summary(project: Project) -> str:
    c = project.counts()
    return " · ".join(
        f"{s}: {c[s]['positive']} {project.positive}, {c[s]['negative']} {project.negative}"
        + (f", {c[s]['unlabelled']} unlabelled" if c[s]["unlabelled"] else "")
        for s in SPLITS
    )


def iter_labelled(project: Project, split: str) -> Sequence[tuple[ImageEntry, Path]]:
    return [(e, project.image_path(e)) for e in project.labelled(split)]
