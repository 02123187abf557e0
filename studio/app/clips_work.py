"""A continuous project's work in the app, as plain functions over ClipsState: no viser, so they are tested directly.

The same path as `studio clips`: frames are sampled evenly through studio.runtime.sources (`sample_clip`), scored
through the score cache (studio.tuning.clips.score_clips), tuned by the same GA engines and saved as the same run
file (`<project>/runs/continuous-<model>.json`), and exported by studio.tuning.clips.export — so a file exported
from the app is the one `studio clips export` writes from that run.
"""

from __future__ import annotations

import json
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from studio import imageio
from studio.app.jobs import Job
from studio.app.tuning_live import carry_forward
from studio.project.clips import ClipEntry, ClipsProject, load_clips_project
from studio.project.format import ProjectError

THUMB_PX = 96  # the longer side of a clip frame's thumbnail
EXPORTS_DIR = "exports"


@dataclass
class ScoredClip:
    """One clip's sampled frames as the app shows them: their times, small copies, and the prompts' similarities."""

    name: str
    times: np.ndarray
    thumbs: list[np.ndarray]  # uint8 RGB, at most THUMB_PX on the longer side
    sims: np.ndarray | None = None  # frames × prompts (None: not scored yet)


@dataclass
class ClipLive:
    """The GA run of the app, generation by generation: (generation, best fit error, mean fit error)."""

    engine: str
    generations: int
    prompts: list = field(default_factory=list)
    rows: list[tuple[int, float, float]] = field(default_factory=list)
    best_weights: np.ndarray | None = None
    run_path: Path | None = None
    stopped: bool = False
    random_weights: bool = False
    lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def record(self, generation: int, best: float, mean: float, weights: np.ndarray) -> None:
        with self.lock:
            self.rows.append((int(generation), -float(best), -float(mean)))  # fitness is −E
            self.best_weights = np.array(weights, dtype=np.float64)

    def series(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        with self.lock:
            rows = list(self.rows)
        if not rows:
            return np.array([0.0, 1.0]), np.zeros(2), np.zeros(2)
        arr = np.array(rows, dtype=np.float64)
        for col in (1, 2):  # an all-zero individual's +inf error: carry the previous generation's
            arr[:, col] = carry_forward(arr[:, col])
        if len(arr) == 1:
            arr = np.vstack([arr, arr + [1, 0, 0]])
        return arr[:, 0].copy(), arr[:, 1].copy(), arr[:, 2].copy()


@dataclass
class ClipsState:
    """The continuous project open in the app and what was computed on it, shared by every browser tab."""

    project: ClipsProject
    data_roots: list[Path] = field(default_factory=list)
    current: str | None = None  # the clip shown in the Clips tab
    scored: dict[str, ScoredClip] = field(default_factory=dict)
    scored_model: str | None = None  # the model the similarities in `scored` came from
    live: ClipLive | None = None
    run: dict[str, Any] | None = None  # the latest saved run of the model below
    work_model: str | None = None  # the model the Tuning, Results and Export tabs use (None: the project's)

    @property
    def model(self) -> str:
        return self.work_model or self.project.model


def labelled_done(cs: ClipsState, name: str) -> float | None:
    """A clip's labelled `done` time when its folder's clip.json (the simulator's) gives one."""
    try:
        entry = cs.project.clip(name)
        meta = cs.project.source_path(entry) / "clip.json"
        doc = json.loads(meta.read_text(encoding="utf-8")) if meta.is_file() else None
    except (OSError, ValueError):  # ProjectError (no such clip) is a ValueError
        return None
    done = doc.get("done") if isinstance(doc, dict) else None
    return float(done) if isinstance(done, (int, float)) and not isinstance(done, bool) else None


def sample_clip(project: ClipsProject, entry: ClipEntry) -> tuple[list[float], list[np.ndarray]]:
    """N frames of one clip evenly in time over its trim (two passes over the source: its clock, then the frames)."""
    from studio.runtime.sources import open_source
    from studio.tuning.clips import sample_times

    path = project.source_path(entry)
    fps = entry.fps or float(project.settings["folder_fps"])
    times = [t for t, _ in open_source(path, topic=entry.topic, folder_fps=fps)]
    if not times:
        raise ValueError(f"clip {entry.name!r}: {path} gave no frames")
    keep = set(sample_times(times, project.n_frames, entry.start, entry.end))
    chosen = [
        (t, rgb)
        for i, (t, rgb) in enumerate(open_source(path, topic=entry.topic, folder_fps=fps))
        if i in keep
    ]
    return [t for t, _ in chosen], [rgb for _, rgb in chosen]


def thumb(rgb: np.ndarray) -> np.ndarray:
    h, w = rgb.shape[:2]
    step = max(1, int(np.ceil(max(h, w) / THUMB_PX)))
    return np.ascontiguousarray(rgb[::step, ::step, :3])


def thumb_png(rgb: np.ndarray) -> bytes:
    return imageio.encode_png(rgb)


def open_clips(arg: str | Path, data_roots: list[Path] | None = None) -> ClipsState:
    project = load_clips_project(arg)
    state = ClipsState(project, list(data_roots or []))
    state.current = project.clips[0].name if project.clips else None
    state.run = latest_run(state)
    return state


def latest_run(state: ClipsState) -> dict[str, Any] | None:
    from studio.tuning import clips as tc

    path = tc.run_path(state.project.root, state.model)
    return tc.load_run(path) if path.exists() else None


def choose_model(state: ClipsState, spec: str) -> None:
    """Work with another model (not saved in the project): its scores and its latest run are shown."""
    from studio.models import SpecError, parse_spec

    try:
        kind = parse_spec(spec).kind
    except SpecError as err:
        raise ProjectError(str(err)) from None
    if kind != "itr":
        raise ProjectError(f"continuous states weight similarities: {spec} is {kind}, not an ITR model")
    state.work_model = None if spec == state.project.model else spec
    state.run = latest_run(state)
    if state.scored_model != state.model:
        state.scored, state.scored_model = {}, None  # another model's similarities


def add_clip(
    state: ClipsState,
    source: str,
    *,
    name: str = "",
    split: str = "opt",
    fps: float | None = None,
    topic: str | None = None,
    start: float | None = None,
    end: float | None = None,
    halfway: float | None = None,
) -> ClipEntry:
    """Add a clip whose source (a video, a folder of frames, a robot log) lies where this server may read."""
    from studio.app import safe

    source = source.strip()
    if not source:
        raise ProjectError("type the path of a video file, a folder of frames or a robot log first")
    p = state.project
    typed = Path(source) if Path(source).is_absolute() else p.root / source
    path = safe.check_path(typed, safe.allowed_roots(p.root, state.data_roots), "clip source")
    entry = ClipEntry(
        name=name.strip() or path.stem,
        source=str(path.relative_to(p.root.resolve()))
        if path.is_relative_to(p.root.resolve())
        else str(path),
        split=split,
        fps=fps,
        topic=topic.strip() if topic else None,
        start=start,
        end=end,
        halfway=halfway,
    )
    p.add_clip(entry)
    p.save()
    state.current = entry.name
    return entry


#: what an upload may be: a video (OpenCV reads it) or a robot log whose image topic the Topic box names
UPLOAD_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".bag", ".mcap")


def save_upload(
    state: ClipsState,
    file_name: str,
    data: bytes,
    *,
    split: str = "opt",
    topic: str | None = None,
    halfway: float | None = None,
) -> ClipEntry:
    """An uploaded video (or robot log) written to <project>/clips/ and added as a clip; a file no frame can be read
    from is refused and removed."""
    import os
    import re

    from studio.atomic import write_bytes_atomic
    from studio.runtime.sources import SourceError, open_source

    base = re.sub(r"[^A-Za-z0-9._-]+", "_", Path(file_name).name).lstrip(".") or "clip"
    if Path(base).suffix.lower() not in UPLOAD_SUFFIXES:
        raise ProjectError(
            f"{file_name}: upload a video or a robot log ({', '.join(UPLOAD_SUFFIXES)}); a folder of frames is "
            "added by its path"
        )
    p = state.project
    target = p.root / "clips" / base
    if target.exists():
        raise ProjectError(f"{target.name} is in the project's clips/ already: rename the file first")
    write_bytes_atomic(target, data)
    try:
        frames = iter(open_source(target, topic=topic or None))
        if next(frames, None) is None:
            raise ProjectError(f"no frame could be read from {target.name}")
        close = getattr(frames, "close", None)
        if close is not None:
            close()  # a generator: lets the reader release the file
        return add_clip(state, str(target), split=split, topic=topic, halfway=halfway)
    except (SourceError, ProjectError, ValueError, OSError) as err:
        os.unlink(target)
        raise ProjectError(f"{file_name}: not added ({err})") from None


def set_clip(
    state: ClipsState,
    name: str,
    *,
    split: str,
    start: float | None,
    end: float | None,
    halfway: float | None,
) -> ClipEntry:
    """Change a clip's split, trim and labelled halfway time (checked as the project file checks them)."""
    import dataclasses

    p = state.project
    old = p.clip(name)
    new = dataclasses.replace(old, split=split, start=start, end=end, halfway=halfway)
    new.check()
    p.clips[p.clips.index(old)] = new
    p.save()
    if (old.start, old.end) != (start, end):
        state.scored.pop(name, None)  # other frames now
    return new


def remove_clip(state: ClipsState, name: str) -> None:
    p = state.project
    p.clips.remove(p.clip(name))
    p.save()
    state.scored.pop(name, None)
    if state.current == name:
        state.current = p.clips[0].name if p.clips else None


def score(job: Job, state: ClipsState, cache: Any = None) -> dict[str, ScoredClip]:
    """Sample every clip and score its frames through the cache (what the cache has costs nothing)."""
    from studio.app.model_work import load_model
    from studio.tuning import clips as tc

    p = state.project
    if not p.clips:
        raise ValueError("no clips yet: add one in the Clips tab")
    model = state.model
    scorer = load_model(job, model)
    job.phase("reading the clips' frames", total=len(p.clips))
    sampled, thumbs = [], {}
    for i, entry in enumerate(p.clips):
        times, frames = sample_clip(p, entry)
        sampled.append((entry.name, times, frames, entry.halfway))
        thumbs[entry.name] = [thumb(f) for f in frames]
        job.progress(i + 1, len(p.clips))
    s = p.settings
    job.phase("scoring what the cache lacks")
    clips, _ = tc.score_clips(
        scorer,
        sampled,
        p.prompts(),
        cache=cache,
        n_rand=int(s["n_rand"]),
        max_shift=float(s["max_shift"]),
        order=str(s["augment_order"]),
        progress=job.progress,
    )
    out = {c.name: ScoredClip(c.name, c.times, thumbs[c.name], c.sims) for c in clips}
    state.scored, state.scored_model = out, model
    return out


def tune(
    job: Job, state: ClipsState, *, engine: str, population: int, generations: int, seed: int, live: ClipLive
) -> dict[str, Any]:
    """The GA on the opt clips (OPT, ONE, ALL), every generation recorded in `live`; saved as `studio clips tune`."""
    from studio.app.model_work import load_model
    from studio.tuning import clips as tc
    from studio.tuning.continuous import Clip
    from studio.tuning.ga_types import GASettings

    p = state.project
    scorer = load_model(job, state.model)
    live.random_weights = bool(getattr(scorer, "random_weights", False))
    missing = [c.name for c in p.clips if c.name not in state.scored or state.scored[c.name].sims is None]
    if missing or state.scored_model != state.model:
        score(job, state)
    prompts = p.prompts()
    live.prompts = list(prompts)
    clips = [Clip(c.name, state.scored[c.name].sims, state.scored[c.name].times, c.halfway) for c in p.clips]
    job.phase(f"{engine} GA, population {population}", total=generations)

    def callback(pr: Any) -> None:
        live.record(pr.generation, pr.best, pr.mean, pr.best_weights)
        job.advance(pr.generation, generations)
        job.report()

    run = tc.tune(
        clips,
        [c.split for c in p.clips],
        np.array([q.polarity for q in prompts], dtype=np.float64),
        engine=engine,
        settings=GASettings(population=population, generations=generations),
        seed=seed,
        callback=callback,
        stop=job.stop_event,
        prompts=prompts,
    )
    run.update({"model": state.model, "weights_sha256": scorer.weights_sha256, "n_frames": p.n_frames})
    path = tc.save_run(tc.run_path(p.root, state.model), run)
    with live.lock:
        live.best_weights = np.asarray(run["settings"]["opt"]["weights"], dtype=np.float64)
        live.run_path, live.stopped = path, bool(run["ga"].get("stopped"))
    state.run = run
    return run


@dataclass
class ClipsExport:
    path: Path
    file_name: str
    text: str
    summary: str


def export(job: Job, state: ClipsState, setting: str) -> ClipsExport:
    """The continuous recognizer of the latest run's setting (ALL from the templates alone without a run), written
    atomically under <project>/exports/."""
    from studio.app.model_work import load_model
    from studio.recognizer.io import save, to_json
    from studio.tuning import clips as tc

    p = state.project
    scorer = load_model(job, state.model)
    job.phase("building the recognizer")
    run = latest_run(state)
    if run is None and setting != "all":
        raise ValueError(
            f"{setting.upper()} needs a tuning run: run the GA in the Tuning tab (ALL needs none)"
        )
    doc = tc.export(p, scorer, setting, run)
    name = f"{p.name}-{setting}.json"
    path = save(doc, p.root / EXPORTS_DIR / name)
    return ClipsExport(path, name, to_json(doc), tc.describe(doc, path))


def render_sim(
    job: Job, state: ClipsState, *, change: str, n_opt: int, n_eval: int, seed: int, fps: float = 6.0
) -> list[ClipEntry]:
    """Render labelled clips of a change in the simulator into <project>/clips/ (`studio clips sim`); the entries
    are added by `add_entries`."""
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    from studio.sim.clips import clip_specs, render_clips

    p = state.project
    if n_opt < 0 or n_eval < 0 or n_opt + n_eval < 1:
        raise ProjectError("render at least one clip")
    specs = clip_specs(n_opt + n_eval, change, seed=seed, fps=fps)
    taken = {c.name for c in p.clips} & {s.name for s in specs}
    if taken:
        raise ProjectError(f"clips {', '.join(sorted(taken))} are there already: choose another seed")
    job.phase(f"rendering {len(specs)} {change} clips", total=len(specs))
    entries = render_clips(p.root / "clips", specs, progress=job.progress)
    return [
        ClipEntry(
            name=e["name"],
            source=str(Path(e["folder"]).relative_to(p.root)),
            split="opt" if i < n_opt else "eval",
            fps=e["fps"],
            halfway=e["halfway"],
        )
        for i, e in enumerate(entries)
    ]


def add_entries(state: ClipsState, entries: list[ClipEntry]) -> list[ClipEntry]:
    """Add rendered clips to the project (under the app's lock: the rendering ran without it)."""
    p = state.project
    for entry in entries:
        p.add_clip(entry)
    p.save()
    if state.current is None and entries:
        state.current = entries[0].name
    return entries
