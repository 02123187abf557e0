"""The Scores tab: compute what the score cache lacks for the project's images and prompts, in the background.

Scores are the model's label-free outputs (studio.scoring.scores): computed once per image, prompt and model, kept on disk,
and reused by tuning, evaluation and the CLI. Only what is missing is computed, so a second press costs nothing.
The work runs in a thread (studio.app.jobs) with a progress bar and an estimate of the time left, so the other
tabs stay usable meanwhile.
"""

from __future__ import annotations

import numpy as np
import viser

from studio.app import actions, jobs
from studio.app.model_work import ScoreReport, score_project, snapshot
from studio.app.safe import code, esc
from studio.app.server import Panel
from studio.app.work_ui import WORK_MODEL, JobView, ModelChoice

SLOT = "scores"
#: Scoring and tuning both run the model: one at a time (two would only share the same cores).
TUNING_SLOT = "tuning"


def report_text(r: ScoreReport) -> str:
    what = f"{r.n_images} images × {r.n_prompts} {esc(r.kind.upper())} prompts with {code(r.model_spec)}"
    if r.computed == 0:
        text = f"**Everything was in the cache:** {what}; nothing had to be computed."
    else:
        text = f"**Scored** {what}: {r.computed} model steps computed in {jobs.format_seconds(r.seconds)}."
    if r.random_weights:
        text += "\n\n⚠ random weights (a tiny test model): these scores mean nothing."
    return text


def models_here_line() -> str:
    """The models whose weights are on this machine, to offer when scoring failed (none: say where to look)."""
    try:
        from studio.models import known_specs

        here = [k.spec for k in known_specs() if k.available]
    except Exception as err:  # the catalogue itself failing must not hide the scoring error
        return f"\n(could not list the models here: {type(err).__name__})"
    if not here:
        return "\nNo listed model has weights on this machine: see the Model tab."
    return "\nModels with weights on this machine (choose one above): " + ", ".join(here)


class ScoresPanel(Panel):
    def build(self) -> None:
        gui = self.gui
        gui.add_markdown(
            "The model's outputs for every image and prompt, kept in a cache on disk (label-free: relabelling "
            "costs nothing). Tuning computes what is missing too; scoring here first shows the progress and "
            "leaves tuning instant."
        )
        self.model = ModelChoice(self)
        self.start_btn = gui.add_button("Compute missing scores", icon=viser.Icon.PLAYER_PLAY, color="green")
        self.stop_btn = gui.add_button(
            "Stop scoring", icon=viser.Icon.PLAYER_STOP, color="red", disabled=True
        )
        self.ready_md = gui.add_markdown("")
        self.view = JobView(gui, unit="model steps")
        self.stale = gui.add_markdown("")
        self.heat_md = gui.add_markdown("")
        self.heat_img = gui.add_image(np.full((8, 8, 3), 255, np.uint8), format="png", visible=False)
        self.heat_plot: viser.GuiPlotlyHandle | None = (
            None  # added with the first heatmap (plotly loads then)
        )
        self.start_btn.on_click(self._start)
        self.stop_btn.on_click(lambda _e: self.app.state.jobs.stop(SLOT))

    def show_ready(self) -> None:
        """Disable Compute while there is nothing it could do, and say why (an empty new project)."""
        from studio.app.work_ui import not_ready

        if self.app.state.jobs.running(SLOT):
            return
        why = not_ready(self.app.state.project, self._kind())
        self.start_btn.disabled = why is not None
        self.ready_md.content = f"<small>Nothing to score yet: {esc(why)}.</small>" if why else ""

    def _kind(self) -> str | None:
        from studio.models import SpecError, parse_spec

        try:
            return parse_spec(actions.work_model(self.app.state)).kind
        except (SpecError, ValueError, KeyError):
            return None

    def refresh(self) -> None:
        self.show_ready()
        self.model.show()
        if not self.app.state.jobs.running(SLOT):
            self.stale.content = ""

    def changed(self, what: str) -> None:
        if what in ("images", "prompts", WORK_MODEL, "model", "states"):
            self.show_ready()
        if what in (WORK_MODEL, "model"):
            self.model.show()
        elif what in ("images", "prompts") and self.app.state.jobs.get(SLOT) is not None:
            self.stale.content = (
                "<small>Images or prompts changed since: press again to score what is new.</small>"
            )

    def _start(self, event: viser.GuiEvent) -> None:
        client = event.client
        with self.app.lock:
            state = self.app.state
            if state.project is None:
                self.app.notify(client, "Not done", "no project is open", color="red")
                return
            project, spec = snapshot(state.project), actions.work_model(state)
            if not self.app.start_job(
                client,
                SLOT,
                f"Scoring with {spec}",
                lambda job: self._score(job, project, spec),
                lambda job: self._show(job, client),
                exclusive_with=(TUNING_SLOT,),
            ):
                return
        self.stale.content = ""

    def _score(self, job: jobs.Job, project, spec: str) -> ScoreReport:
        """The job: score what is missing, then read the heatmap's matrix from the cache — here, in the job, so
        the final report only draws it and the buttons come back the moment the job is done."""
        report = score_project(job, project, spec)
        job.phase("reading the scores for the heatmap")
        self._heat = self._heatmap(project, spec)
        return report

    def _heatmap(self, project, spec: str):
        from studio.app.heatmap import heatmap
        from studio.app.model_work import scorer_for

        try:
            return heatmap(project, scorer_for(spec))
        except (ValueError, OSError) as err:
            return str(err)

    def _show(self, job: jobs.Job, client: viser.ClientHandle | None) -> None:
        st = job.status
        extra = report_text(job.result) if st.state == "done" and job.result is not None else ""
        if st.state == "stopped":
            extra = "What was computed before the stop is kept in the cache; press again to go on."
        self.start_btn.disabled = st.running  # first: usable as soon as "done" shows
        if not st.running:
            self.show_ready()
            self.app.update_header()  # the first steps: Score done
        self.stop_btn.disabled = not st.running or st.stop_requested
        self.view.show(st, extra)
        if st.state == "done" and job.result is not None:
            self._draw_heatmap(self._heat)
        if st.state == "failed":
            self.app.notify(client, "Scoring failed", (st.error or "") + models_here_line(), color="red")

    def _draw_heatmap(self, h) -> None:
        """Images × prompts, as the job read them (no cache read here): what the model says, before tuning."""
        from studio.app.heatmap import figure, plot_height

        if h is None:
            return
        if isinstance(h, str):
            self.heat_md.content = f"<small>no heatmap: {esc(h)}</small>"
            self.heat_img.visible = False
            if self.heat_plot is not None:
                self.heat_plot.visible = False
            return
        self.heat_md.content = f"**Scores** <small>{esc(h.caption)}</small>"
        try:
            fig = figure(h)
        except ImportError:  # plotly missing (it is in the studio extra): the picture without axes
            self.heat_img.image = h.rgb
            self.heat_img.visible = True
            return
        # viser 1.1.1's Plotly component reads `aspect` as height over width (its uPlot one as width over
        # height): measured in chromium, a 1375 px wide panel drew aspect 4 as 5.6k px tall.
        aspect = plot_height(len(h.rows)) / 1300  # within one screen in a wide panel
        if self.heat_plot is None:
            with self.tab:  # called from the job's thread: say which tab it goes in
                self.heat_plot = self.gui.add_plotly(fig, aspect=aspect, order=self.heat_md.order + 0.5)
        else:
            self.heat_plot.figure, self.heat_plot.aspect = fig, aspect
            self.heat_plot.visible = True
        self.heat_img.visible = False
