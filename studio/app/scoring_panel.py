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
        self.view = JobView(gui, unit="model steps")
        self.stale = gui.add_markdown("")
        self.heat_md = gui.add_markdown("")
        self.heat_img = gui.add_image(np.full((8, 8, 3), 255, np.uint8), format="png", visible=False)
        self.start_btn.on_click(self._start)
        self.stop_btn.on_click(lambda _e: self.app.state.jobs.stop(SLOT))

    def refresh(self) -> None:
        self.model.show()
        if not self.app.state.jobs.running(SLOT):
            self.stale.content = ""

    def changed(self, what: str) -> None:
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
            try:
                state.jobs.start(
                    SLOT,
                    f"Scoring with {spec}",
                    lambda job: score_project(job, project, spec),
                    lambda job: self._show(job, client),
                    exclusive_with=(TUNING_SLOT,),
                )
            except jobs.JobBusy as err:
                self.app.notify(client, "Not started", str(err), color="yellow", seconds=6)
                return
        self.stale.content = ""

    def _show(self, job: jobs.Job, client: viser.ClientHandle | None) -> None:
        st = job.status
        extra = report_text(job.result) if st.state == "done" and job.result is not None else ""
        if st.state == "stopped":
            extra = "What was computed before the stop is kept in the cache; press again to go on."
        self.view.show(st, extra)
        if st.state == "done" and job.result is not None:
            self._show_heatmap()
        self.start_btn.disabled = st.running
        self.stop_btn.disabled = not st.running or st.stop_requested
        if st.state == "failed":
            self.app.notify(client, "Scoring failed", st.error or "", color="red")

    def _show_heatmap(self) -> None:
        """Images × prompts from the cache (instant after scoring): what the model says, before any tuning."""
        from studio.app.heatmap import heatmap
        from studio.app.model_work import scorer_for

        with self.app.lock:
            if self.app.state.project is None:
                return
            project, spec = snapshot(self.app.state.project), actions.work_model(self.app.state)
        try:
            h = heatmap(project, scorer_for(spec))
        except (ValueError, OSError) as err:
            self.heat_md.content = f"<small>no heatmap: {esc(err)}</small>"
            self.heat_img.visible = False
            return
        self.heat_md.content = f"**Scores** <small>{esc(h.caption)}</small>"
        self.heat_img.image = h.rgb
        self.heat_img.visible = True
