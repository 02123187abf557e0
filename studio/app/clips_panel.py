"""The Clips tab of a continuous project: the clip list, adding a clip, and the current clip's curve.

A clip is a video file, a folder of frames or a robot log (with its image topic) on this machine, typed as a path
(where `studio serve` may read: the project, projects/, the studio's home, --data-root folders), as `studio clips
add` takes it; a recorded clip is usually big and already on the robot's disk, so it is not uploaded. The current
clip's plot is its weighted similarity over time (the latest run's OPT weights, equal weights before one), the
fitted sigmoid, the fitted and labelled halfway times, and its sampled frames as thumbnails under the time axis;
the Frame slider shows one frame large and rings its point. Trim (start, end) and the labelled halfway time are
edited here; a new trim samples other frames, so that clip is scored again.
"""

from __future__ import annotations

import html
import math

import numpy as np
import viser

from studio.app import clips_figure as cf
from studio.app import clips_work as cw
from studio.app import jobs, viser_patches
from studio.app.continuous_app import CLIPS, RUN, SCORES, ClipsPanelBase
from studio.app.work_ui import JobView
from studio.project.clips import SPLITS
from studio.project.format import ProjectError

NONE = "(no clips yet)"
SIM_SLOT = "clip-sim"
#: viser 1.1.1 reads a Plotly plot's aspect as height over width (studio.app.scoring_panel says how it was measured)
ASPECT = 0.45
BLANK = np.full((8, 8, 3), 255, dtype=np.uint8)


def optional_seconds(text: str, what: str) -> float | None:
    """A typed number of seconds, or None for an empty box; ProjectError naming the box otherwise."""
    text = (text or "").strip()
    if not text:
        return None
    try:
        value = float(text)
    except ValueError:
        raise ProjectError(f"{what} must be a number of seconds (or empty), not {text[:40]!r}") from None
    if not math.isfinite(value):
        raise ProjectError(f"{what} must be a finite number of seconds")
    return value


def _num(value: float | None) -> str:
    return "" if value is None else f"{value:g}"


def current_weights(cs: cw.ClipsState) -> tuple[np.ndarray, str]:
    """The weights the current clip's curve is drawn with, and what they are in words."""
    prompts = cs.project.prompts()
    run = cs.run
    if run is not None and run.get("prompts") == [[p.text, int(p.polarity)] for p in prompts]:
        return np.asarray(
            run["settings"]["opt"]["weights"], dtype=np.float64
        ), "OPT (the latest run's weights)"
    return np.ones(len(prompts)), "ALL (equal weights: no run of these prompts yet)"


def clip_table(cs: cw.ClipsState) -> str:
    """The clip list: name, split, source, frames sampled, trim, labelled halfway and the fitted one."""
    p = cs.project
    if not p.clips:
        return "<div class='studio-clips' data-clips='0'><small>No clips yet: add one below.</small></div>"
    weights, _ = current_weights(cs)
    polarity = np.array([q.polarity for q in p.prompts()], dtype=np.float64)
    rows = []
    for c in p.clips:
        sc = cs.scored.get(c.name)
        frames = f"{len(sc.times)}" if sc is not None else f"({p.n_frames})"
        fit_half = ""
        if sc is not None and sc.sims is not None and sc.sims.shape[1] == polarity.size:
            half = cf.fitted(sc.times, cf.weighted(sc.sims, polarity, weights))["halfway"]
            fit_half = "" if half is None else f"{half:.2f}"
        trim = (
            "whole"
            if c.start is None and c.end is None
            else f"{_num(c.start) or 'start'}–{_num(c.end) or 'end'}"
        )
        mark = " style='font-weight:bold;background:#eef4ff'" if c.name == cs.current else ""
        rows.append(
            f"<tr data-clip='{html.escape(c.name)}'{mark}><td>{html.escape(c.name)}</td><td>{c.split}</td>"
            f"<td>{frames}</td><td>{trim}</td><td>{_num(c.halfway)}</td><td>{fit_half}</td></tr>"
        )
    return (
        f"<div class='studio-clips' data-clips='{len(p.clips)}' style='font-size:12px'><table style='width:100%'>"
        "<tr><th align=left>clip</th><th>split</th><th>frames</th><th>trim (s)</th><th>halfway (s)</th>"
        "<th>fit (s)</th></tr>" + "".join(rows) + "</table><small>frames: sampled (in brackets: to sample, "
        "not scored yet); halfway: labelled; fit: the fitted sigmoid's.</small></div>"
    )


class ClipsPanel(ClipsPanelBase):
    def build(self) -> None:
        gui = self.gui
        gui.add_markdown(
            "Each clip is one change from the start state to the end state. The studio samples "
            "frames evenly in time over its trim, scores them (Tuning tab) and fits the weighted similarity to a "
            "sigmoid (docs/continuous.md)."
        )
        self.table = gui.add_html(clip_table(self.cs))
        self.pick = gui.add_dropdown("Current clip", (NONE,), initial_value=NONE)
        self.plot_md = gui.add_markdown("")
        self.plot = gui.add_plotly(
            cf.clip_figure("", [0.0, 1.0], [0.0, 0.0], None), aspect=ASPECT, visible=False
        )
        self.frame = gui.add_slider("Frame", min=0, max=1, step=1, initial_value=0, visible=False)
        self.image = gui.add_image(BLANK, label="frame", format="png", visible=False)
        with gui.add_folder("This clip: split, trim, labelled halfway"):
            self.split = gui.add_dropdown("Split", SPLITS, initial_value="opt")
            self.start = gui.add_text(
                "Start (s)", "", hint="trim: where the change starts; empty: the clip's start"
            )
            self.end = gui.add_text("End (s)", "", hint="trim: where it ends; empty: the clip's end")
            self.halfway = gui.add_text("Halfway (s)", "", hint="the labelled halfway time, for evaluation")
            self.save_btn = gui.add_button("Save this clip")
            self.remove_btn = gui.add_button("Remove this clip from the project", color="red")
        with gui.add_folder("Add a clip"):
            self.source = gui.add_text(
                "Source", "", hint="a video file, a folder of frames or a robot log (a path on this machine)"
            )
            self.name = gui.add_text("Name", "", hint="empty: the file's name")
            self.add_split = gui.add_dropdown("Split ", SPLITS, initial_value="opt")
            self.fps = gui.add_text("Folder fps", "", hint="a folder of frames: frames per second (empty: the "
                                    "project's)")  # fmt: skip
            self.topic = gui.add_text("Topic", "", hint="a robot log: its image topic")
            self.add_half = gui.add_text("Halfway (s) ", "", hint="the labelled halfway time, if known")
            self.add_btn = gui.add_button("Add the clip", icon=viser.Icon.PLUS, color="green")
            self.upload = gui.add_upload_button(
                "Or upload a video (or robot log)",
                icon=viser.Icon.UPLOAD,
                hint="saved in the project's clips/ and added with the split, topic and halfway above",
            )
        with gui.add_folder("Render clips in the simulator", expand_by_default=not self.cs.project.clips):
            gui.add_markdown(
                "<small>The room's door swinging open, or its lamp coming up, at several speeds and starting "
                "times, labelled from the geometry (halfway and done): what `studio clips sim` renders.</small>"
            )
            self.sim_change = gui.add_dropdown("Change", ("door", "light"), initial_value="door")
            self.sim_opt = gui.add_number("Clips to tune on", initial_value=6, min=0, max=50, step=1)
            self.sim_eval = gui.add_number("Clips held out", initial_value=2, min=0, max=50, step=1)
            self.sim_seed = gui.add_number("Seed ", initial_value=0, min=0, step=1)
            self.sim_fps = gui.add_number("Frames per second", initial_value=6.0, min=0.5, max=30.0, step=0.5)
            self.sim_btn = gui.add_button("Render and add", icon=viser.Icon.MOVIE)
            self.sim_view = JobView(gui, unit="clips")
        self.sim_btn.on_click(self._render)
        self.pick.on_update(self._picked)
        self.frame.on_update(lambda _e: self._show_frame())
        self.save_btn.on_click(self._save)
        self.remove_btn.on_click(self._remove)
        self.add_btn.on_click(self._add)
        viser_patches.on_each_upload(self.app.server, self.upload, self._uploaded)
        self._showing = False

    def refresh(self) -> None:
        self.show()

    def changed(self, what: str) -> None:
        if what in (CLIPS, SCORES, RUN):
            self.show()

    # -- showing ------------------------------------------------------------------------------------------------
    def show(self) -> None:
        cs = self.cs
        names = [c.name for c in cs.project.clips]
        if cs.current not in names:
            cs.current = names[0] if names else None
        self._showing = True
        try:
            self.pick.options = names or [NONE]
            self.pick.value = cs.current or NONE
        finally:
            self._showing = False
        self.table.content = clip_table(cs)
        for h in (self.save_btn, self.remove_btn):
            h.disabled = cs.current is None
        if cs.current is not None:
            c = cs.project.clip(cs.current)
            self.split.value = c.split
            self.start.value, self.end.value, self.halfway.value = _num(c.start), _num(c.end), _num(c.halfway)
        self.show_plot()

    def show_plot(self) -> None:
        cs = self.cs
        sc = cs.scored.get(cs.current) if cs.current is not None else None
        if sc is None or sc.sims is None:
            self.plot.visible = self.frame.visible = self.image.visible = False
            self.plot_md.content = (
                ""
                if cs.current is None
                else "<small>Not scored yet: press **Score the clips** in the Tuning "
                "tab to see this clip's curve and frames.</small>"
            )
            return
        weights, which = current_weights(cs)
        polarity = np.array([q.polarity for q in cs.project.prompts()], dtype=np.float64)
        if sc.sims.shape[1] != polarity.size:
            self.plot.visible = False
            self.plot_md.content = "<small>The prompts changed since scoring: score the clips again.</small>"
            return
        f = cf.fitted(sc.times, cf.weighted(sc.sims, polarity, weights))
        entry = cs.project.clip(sc.name)
        n = len(sc.times)
        sel = min(int(self.frame.value), n - 1)
        self.plot.figure = cf.clip_figure(
            sc.name,
            sc.times,
            f["curve"],
            f["fitted"],
            halfway=f["halfway"],
            labelled=entry.halfway,
            labelled_done=cw.labelled_done(cs, sc.name),
            thumbs=sc.thumbs,
            selected=sel,
            title=f"{sc.name} · {which.split(' ')[0]} weights",
        )
        err = "–" if f["error"] is None else f"{f['error']:.4f}"
        self.plot_md.content = (
            f"<small>{n} frames; the weighted similarity with {which}, normalised; fit error {err}. "
            "Thumbnails: each frame under its time (hover a point: its frame number and time; the slider shows "
            "it large).</small>"
        )
        self.plot.visible = True
        self.frame.max = max(1, n - 1)
        self.frame.visible = self.image.visible = True
        self._show_frame(redraw=False)

    def _show_frame(self, redraw: bool = True) -> None:
        cs = self.cs
        sc = cs.scored.get(cs.current) if cs.current is not None else None
        if sc is None:
            return
        i = min(int(self.frame.value), len(sc.thumbs) - 1)
        self.image.image = sc.thumbs[i]
        self.image.label = f"frame {i} · t = {sc.times[i]:.2f} s"
        if redraw:
            self.show_plot()

    # -- edits --------------------------------------------------------------------------------------------------
    def _picked(self, event: viser.GuiEvent) -> None:
        if self._showing or self.pick.value == NONE:
            return
        with self.app.lock:
            self.cs.current = self.pick.value
            self.frame.value = 0
            self.show()

    def _save(self, event: viser.GuiEvent) -> None:
        cs = self.cs
        if cs.current is None:
            return

        def save() -> object:
            return cw.set_clip(
                cs,
                cs.current,
                split=self.split.value,
                start=optional_seconds(self.start.value, "Start"),
                end=optional_seconds(self.end.value, "End"),
                halfway=optional_seconds(self.halfway.value, "Halfway"),
            )

        if self.app.edit(event.client, CLIPS, save) is not None:
            self.app.notify(event.client, "Saved", f"clip {cs.current}", color="green")

    def _remove(self, event: viser.GuiEvent) -> None:
        name = self.cs.current
        if name is not None:
            self.app.edit(event.client, CLIPS, cw.remove_clip, self.cs, name)

    def _add(self, event: viser.GuiEvent) -> None:
        def add() -> object:
            fps = optional_seconds(self.fps.value, "Folder fps")
            if fps is not None and fps <= 0:
                raise ProjectError("Folder fps must be positive")
            return cw.add_clip(
                self.cs,
                self.source.value,
                name=self.name.value,
                split=self.add_split.value,
                fps=fps,
                topic=self.topic.value or None,
                halfway=optional_seconds(self.add_half.value, "Halfway"),
            )

        entry = self.app.edit(event.client, CLIPS, add)
        if entry is not None:
            self.source.value = self.name.value = self.add_half.value = ""
            self.app.notify(event.client, "Clip added", f"{entry.name} ({entry.split})", color="green")

    def _uploaded(self, client: viser.ClientHandle | None, file) -> object:
        """One uploaded file (viser_patches.on_each_upload: in order, one at a time)."""

        def save() -> object:
            return cw.save_upload(
                self.cs,
                file.name,
                file.content,
                split=self.add_split.value,
                topic=self.topic.value or None,
                halfway=optional_seconds(self.add_half.value, "Halfway"),
            )

        entry = self.app.edit(client, CLIPS, save)
        if entry is not None:
            self.app.notify(client, "Clip uploaded", f"{entry.name} ({entry.split}) in clips/", color="green")
        return entry

    def _render(self, event: viser.GuiEvent) -> None:
        client = event.client
        try:
            n_opt = whole(self.sim_opt.value, "Clips to tune on")
            n_eval = whole(self.sim_eval.value, "Clips held out")
            seed = whole(self.sim_seed.value, "Seed")
            fps = float(self.sim_fps.value)
            if not 0.5 <= fps <= 30.0:
                raise ProjectError(f"Frames per second must be in [0.5, 30], not {fps:g}")
        except ProjectError as err:
            self.app.notify(client, "Not started", str(err), color="red")
            return
        change = self.sim_change.value
        self.app.start_job(
            client,
            SIM_SLOT,
            f"Rendering {n_opt + n_eval} {change} clips",
            lambda job: cw.render_sim(
                job, self.cs, change=change, n_opt=n_opt, n_eval=n_eval, seed=seed, fps=fps
            ),
            lambda job: self._rendered(job, client),
        )

    def _rendered(self, job: jobs.Job, client: viser.ClientHandle | None) -> None:
        st = job.status
        self.sim_view.show(st)
        self.sim_btn.disabled = st.running
        if st.state == "failed":
            self.app.notify(client, "Rendering failed", st.error or "", color="red")
        elif st.state == "done" and job.result:
            added = self.app.edit(client, CLIPS, cw.add_entries, self.cs, job.result)
            if added:
                self.app.notify(
                    client, f"Added {len(added)} clips", ", ".join(e.name for e in added), color="green"
                )


def whole(value: object, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or value != int(value) or value < 0:
        raise ProjectError(f"{what} must be a whole number of at least 0, not {value!r}")
    return int(value)
