"""A continuous project: a folder whose project.json names `"form": "continuous"` and holds clips, not images.

Each clip is one change from the start state to the end state: a video file, a folder of frames or a robot log
(with its image topic), optionally trimmed to [start, end] seconds of its own clock, with the labelled halfway time
where known and its split (`opt`: the GA tunes on it; `eval`: held out). Sources are paths relative to the project
folder (or absolute). Reading frames is not done here (the project package imports no runtime): the CLI samples
them through studio.runtime.sources and studio.tuning.clips scores them.

    {"format": "state-studio-project", "version": 1, "form": "continuous", "name": ...,
     "states": {"start": "closed", "end": "open"},
     "templates": {"itr": ["{, the photo of} {a, the} [open, closed] door"]},   first alternative: the end state
     "extra_prompts": {"itr": [["a door swinging open", 1]]},                    1: end state, -1: start state
     "model": "openclip:...", "settings": {"n_frames": 16, "n_rand": 5, "max_shift": 0.1, ...},
     "clips": [{"name": "door-0", "source": "clips/door-0", "fps": 10, "topic": null, "start": null,
                "end": null, "halfway": 1.9, "split": "opt"}]}
"""

from __future__ import annotations

import json
import math
import os
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from studio.atomic import write_text_atomic
from studio.project.folder import PROJECT_FILE, resolve_project
from studio.project.format import DEFAULT_MODEL, FORMAT, NEW_PROJECT_ORDER, VERSION, ProjectError

FORM = "continuous"
SPLITS = ("opt", "eval")
DEFAULT_SETTINGS: dict[str, Any] = {
    "n_frames": 16,  # frames sampled evenly per clip
    "n_rand": 5,
    "max_shift": 0.1,
    "augment_order": "resize-then-shift",
    "seed": 0,
    "folder_fps": 10.0,  # a folder of frames has no clock: frame i is at i / fps seconds unless the clip says
}
MAX_CLIPS = 10_000
MAX_FRAMES = 1000
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,99}$")


def is_continuous_project(arg: str | os.PathLike) -> bool:
    """Whether ARG (a folder or a name under projects/) is a continuous project, by its project.json's `form`."""
    try:
        doc = json.loads((resolve_project(arg) / PROJECT_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return isinstance(doc, dict) and doc.get("form") == FORM


@dataclass
class ClipEntry:
    name: str
    source: str
    split: str = "opt"
    fps: float | None = None  # folders only: frames per second
    topic: str | None = None  # robot logs only
    start: float | None = None  # trim, seconds on the clip's clock
    end: float | None = None
    halfway: float | None = None  # labelled halfway time, seconds on the clip's clock

    def check(self) -> None:
        if not isinstance(self.name, str) or not _NAME.match(self.name):
            raise ProjectError(
                f"clip name {self.name!r}: letters, digits, '.', '_' or '-', at most 100 characters"
            )
        if not isinstance(self.source, str) or not self.source.strip():
            raise ProjectError(
                f"clip {self.name!r}: 'source' must name a video, a folder of frames or a robot log"
            )
        if self.split not in SPLITS:
            raise ProjectError(f"clip {self.name!r}: 'split' must be 'opt' or 'eval', not {self.split!r}")
        for key in ("fps", "start", "end", "halfway"):
            value = getattr(self, key)
            if value is not None and (
                isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value)
            ):
                raise ProjectError(
                    f"clip {self.name!r}: {key!r} must be a number of seconds or null, not {value!r}"
                )
        if self.fps is not None and not self.fps > 0:
            raise ProjectError(f"clip {self.name!r}: 'fps' must be positive")
        if self.start is not None and self.end is not None and not self.end > self.start:
            raise ProjectError(
                f"clip {self.name!r}: 'end' ({self.end}) must come after 'start' ({self.start})"
            )
        if self.topic is not None and not isinstance(self.topic, str):
            raise ProjectError(f"clip {self.name!r}: 'topic' must be a topic name or null")


@dataclass
class ClipsProject:
    root: Path
    name: str
    start_state: str
    end_state: str
    templates: list[str] = field(default_factory=list)
    extras: list[tuple[str, int]] = field(default_factory=list)
    model: str = DEFAULT_MODEL
    settings: dict[str, Any] = field(default_factory=lambda: dict(DEFAULT_SETTINGS))
    clips: list[ClipEntry] = field(default_factory=list)

    form = FORM

    @property
    def n_frames(self) -> int:
        return int(self.settings.get("n_frames", DEFAULT_SETTINGS["n_frames"]))

    def source_path(self, clip: ClipEntry) -> Path:
        path = Path(clip.source)
        return path if path.is_absolute() else self.root / path

    def clip(self, name: str) -> ClipEntry:
        for c in self.clips:
            if c.name == name:
                return c
        raise ProjectError(
            f"{self.root}: no clip named {name!r} (clips: {', '.join(c.name for c in self.clips)})"
        )

    def prompts(self) -> list[Any]:
        """The expanded prompts: +1 describes the end state, −1 the start state (studio.prompts.expand)."""
        from studio.prompts import expand

        return expand(self.templates, self.extras)

    def to_json(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "version": VERSION,
            "form": FORM,
            "name": self.name,
            "states": {"start": self.start_state, "end": self.end_state},
            "templates": {"itr": list(self.templates)},
            "extra_prompts": {"itr": [[t, int(p)] for t, p in self.extras]},
            "model": self.model,
            "settings": dict(self.settings),
            "clips": [asdict(c) for c in self.clips],
        }

    def save(self) -> Path:
        return write_text_atomic(self.root / PROJECT_FILE, json.dumps(self.to_json(), indent=2) + "\n")

    def add_clip(self, entry: ClipEntry) -> ClipEntry:
        entry.check()
        if any(c.name == entry.name for c in self.clips):
            raise ProjectError(f"{self.root}: a clip named {entry.name!r} is already there")
        if len(self.clips) >= MAX_CLIPS:
            raise ProjectError(f"{self.root}: a project holds at most {MAX_CLIPS} clips")
        if not self.source_path(entry).exists():
            raise ProjectError(f"clip {entry.name!r}: {self.source_path(entry)} does not exist")
        self.clips.append(entry)
        return entry


def _field(doc: dict, key: str, kind: type, where: str) -> Any:
    value = doc.get(key)
    if not isinstance(value, kind):
        raise ProjectError(f"{where}: field {key!r} must be {kind.__name__}, not {value!r}")
    return value


def load_clips_project(arg: str | os.PathLike) -> ClipsProject:
    """Read and check a continuous project's project.json; ProjectError names the field."""
    root = resolve_project(arg)
    pfile = root / PROJECT_FILE
    try:
        doc = json.loads(pfile.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ProjectError(f"{root}: no {PROJECT_FILE}; create one with `studio clips new {root}`") from None
    except (OSError, ValueError) as err:
        raise ProjectError(f"{pfile}: cannot be read as JSON ({err})") from None
    where = str(pfile)
    if not isinstance(doc, dict) or doc.get("form") != FORM:
        raise ProjectError(f"{where}: not a continuous project ('form' is not {FORM!r})")
    if doc.get("format") != FORMAT or doc.get("version") != VERSION:
        raise ProjectError(f"{where}: 'format' must be {FORMAT!r} and 'version' {VERSION}")
    states = _field(doc, "states", dict, where)
    start, end = states.get("start"), states.get("end")
    if not (
        isinstance(start, str) and isinstance(end, str) and start.strip() and end.strip() and start != end
    ):
        raise ProjectError(f"{where}: 'states' needs two different names, 'start' and 'end'")
    templates = _field(doc, "templates", dict, where).get("itr", [])
    extras = (doc.get("extra_prompts") or {}).get("itr", [])
    if not isinstance(templates, list) or not all(isinstance(t, str) for t in templates):
        raise ProjectError(f"{where}: 'templates.itr' must be a list of template strings")
    if not isinstance(extras, list) or not all(
        isinstance(e, list) and len(e) == 2 and isinstance(e[0], str) and e[1] in (1, -1) for e in extras
    ):
        raise ProjectError(f"{where}: 'extra_prompts.itr' must be [text, 1 or -1] pairs (1: the end state)")
    settings = {**DEFAULT_SETTINGS, **_field(doc, "settings", dict, where)}
    n = settings["n_frames"]
    if isinstance(n, bool) or not isinstance(n, int) or not 3 <= n <= MAX_FRAMES:
        raise ProjectError(f"{where}: 'settings.n_frames' must be an integer in [3, {MAX_FRAMES}], not {n!r}")
    clips_raw = _field(doc, "clips", list, where)
    if len(clips_raw) > MAX_CLIPS:
        raise ProjectError(f"{where}: at most {MAX_CLIPS} clips")
    known = set(ClipEntry.__dataclass_fields__)
    clips = []
    for i, c in enumerate(clips_raw):
        if not isinstance(c, dict) or set(c) - known or "name" not in c or "source" not in c:
            raise ProjectError(
                f"{where}: clips[{i}] must be an object with name, source and only {sorted(known)}"
            )
        entry = ClipEntry(**c)
        entry.check()
        clips.append(entry)
    names = [c.name for c in clips]
    if len(set(names)) != len(names):
        raise ProjectError(f"{where}: two clips share a name")
    model = doc.get("model") or DEFAULT_MODEL
    return ClipsProject(
        root,
        str(doc.get("name") or root.name),
        start,
        end,
        list(templates),
        [(t, int(p)) for t, p in extras],
        str(model),
        settings,
        clips,
    )


def create_clips_project(
    folder: str | os.PathLike,
    *,
    start: str,
    end: str,
    templates: list[str] | None = None,
    model: str = DEFAULT_MODEL,
    name: str | None = None,
) -> ClipsProject:
    """A new continuous project folder (refused where a project.json already is)."""
    root = Path(folder)
    if (root / PROJECT_FILE).exists():
        raise ProjectError(f"{root}: a project is already there")
    if not start.strip() or not end.strip() or start == end:
        raise ProjectError("a continuous project needs two different state names: --states START,END")
    root.mkdir(parents=True, exist_ok=True)
    project = ClipsProject(
        root,
        name or root.name,
        start,
        end,
        list(templates or [f"{{a, the}} photo of {{a, the}} [{end}, {start}]"]),
        model=model,
        settings={**DEFAULT_SETTINGS, "augment_order": NEW_PROJECT_ORDER},
    )
    project.prompts()  # a template that cannot be expanded is refused before anything is written
    project.save()
    return project
