"""The Tuning tab of a continuous project: score the clips' frames, run the GA and watch it — per-prompt weight bars
and the mean fit error per generation — with a Stop that keeps the best weights so far.

Scoring and the GA are jobs (studio.app.jobs), as in the discrete Tuning tab: the view is redrawn from the run's
record a few times a second and once more at the end. The engines are the same (`fast`, `deap`) with the paper's
settings as defaults; the run is saved where `studio clips tune` saves it, so `studio clips eval` and export see it.
"""

from __future__ import annotations

import threading

import viser

from studio.app import clips_work as cw
from studio.app import jobs
from studio.app.continuous_app import RANDOM_NOTE, RUN, SCORES, ClipsPanelBase
from studio.app.model_panel import RANDOM_NOTE as TINY_NOTE
from studio.app.model_panel import is_tiny, model_specs
from studio.app.model_work import ga_settings, seed_value
from studio.app.safe import code
from studio.app.tuning_live import thinned
from studio.app.tuning_panel import weight_bars_html
from studio.app.work_ui import JobView
from studio.tuning.ga import ENGINES, GASettings

SCORE_SLOT, SLOT = "clip-scores", "clip-tuning"

SERIES = (
    viser.uplot.Series(label="generation"),
    viser.uplot.Series(label="best fit error E", stroke="#1c64c8", width=2),
    viser.uplot.Series(label="mean fit error", stroke="#8fb3e6", width=1),
)
AXES = (viser.uplot.Axis(label="generation"), viser.uplot.Axis(label="mean fit error (MSE)"))


def live_line(live: cw.ClipLive | None) -> str:
    if live is None or not live.rows:
        return ""
    gen, best, mean = live.rows[-1]
    text = (
        f"generation **{gen}** / {live.generations} · best mean fit error E **{best:.5f}** · population mean "
        f"{mean:.5f} (the fit's MSE over the opt clips; lower is better)"
    )
    if live.run_path is not None:
        how = "stopped early: the best weights so far are kept and" if live.stopped else "finished and"
        text += f"\n\nRun {how} saved as {code(live.run_path)} (what `studio clips eval` and export use)."
    if live.random_weights:
        text += f"\n\n{RANDOM_NOTE}"
    return text


class ClipsTuningPanel(ClipsPanelBase):
    def build(self) -> None:
        gui = self.gui
        gui.add_markdown(
            "**1. Score the clips**: each clip's frames (sampled evenly in time), every prompt, through the "
            "score cache (a re-run scores nothing twice)."
        )
        self.score_btn = gui.add_button("Score the clips", icon=viser.Icon.PLAYER_PLAY)
        self.score_view = JobView(gui, unit="steps")
        gui.add_markdown(
            "**2. Run the GA**: one weight per prompt, minimising the sigmoid fit's mean error over the opt clips "
            "(the paper's settings: population 300, 1000 generations). `fast` and `deap` run the same operators."
        )
        d = GASettings()
        self.model = gui.add_dropdown(
            "Model", model_specs(self.cs.project.model), initial_value=self.cs.project.model,
            hint="the ITR model the clips are scored, tuned and exported with (the project's unless chosen here)",
        )  # fmt: skip
        self.model_md = gui.add_markdown("")
        self.model.on_update(self._model_chosen)
        self.engine = gui.add_dropdown("Engine", ENGINES, initial_value="fast")
        self.population = gui.add_number("Population", initial_value=d.population, min=2, step=1)
        self.generations = gui.add_number("Generations", initial_value=d.generations, min=0, step=1)
        self.seed = gui.add_number("Seed", initial_value=0, min=0, step=1)
        self.run_btn = gui.add_button("Run the GA", icon=viser.Icon.PLAYER_PLAY, color="green")
        self.stop_btn = gui.add_button(
            "Stop (keep the best so far)", icon=viser.Icon.PLAYER_STOP, color="red", disabled=True
        )
        self.view = JobView(gui, unit="generations")
        self.live_md = gui.add_markdown("")
        self.plot = gui.add_uplot(
            cw.ClipLive("fast", 0).series(), SERIES, title="Mean fit error per generation", axes=AXES,
            aspect=2.4, visible=False,
        )  # fmt: skip
        with gui.add_folder("Best weights so far (one bar per prompt)"):
            self.bars = gui.add_html(weight_bars_html([], None, -1))
        self._push_lock = threading.Lock()
        self.score_btn.on_click(self._score)
        self.run_btn.on_click(self._start)
        self.stop_btn.on_click(lambda _e: self.app.state.jobs.stop(SLOT))

    def refresh(self) -> None:
        self.seed.value = int(self.cs.project.settings.get("seed", 0))
        self.show_model()
        self.show_ready()

    def changed(self, what: str) -> None:
        self.show_ready()

    def _model_chosen(self, event: viser.GuiEvent) -> None:
        if event.client is None or self.model.value == self.cs.model:
            return
        self.app.edit(event.client, RUN, cw.choose_model, self.cs, self.model.value)
        self.show_model()

    def show_model(self) -> None:
        spec = self.cs.model
        if self.model.value != spec:
            self.model.value = spec
        own = (
            "the project's model"
            if spec == self.cs.project.model
            else f"the project's is {code(self.cs.project.model)}"
        )
        self.model_md.content = f"<small>{own}" + (f" · ⚠ {TINY_NOTE}" if is_tiny(spec) else "") + "</small>"

    def show_ready(self) -> None:
        p = self.cs.project
        busy = self.app.state.jobs.running(SLOT) or self.app.state.jobs.running(SCORE_SLOT)
        self.score_btn.disabled = busy or not p.clips
        self.run_btn.disabled = busy or not any(c.split == "opt" for c in p.clips)

    def _score(self, event: viser.GuiEvent) -> None:
        client = event.client
        self.app.start_job(
            client,
            SCORE_SLOT,
            f"Scoring the clips with {self.cs.model}",
            lambda job: cw.score(job, self.cs),
            lambda job: self._scored(job, client),
            exclusive_with=(SLOT,),
        )

    def _scored(self, job: jobs.Job, client: viser.ClientHandle | None) -> None:
        st = job.status
        extra = ""
        if st.state == "done" and job.result is not None:
            n = sum(len(s.times) for s in job.result.values())
            extra = f"<small>{len(job.result)} clips, {n} frames scored.</small>"
        self.score_view.show(st, extra)
        self.show_ready()
        if st.state == "failed":
            self.app.notify(client, "Scoring failed", st.error or "", color="red")
        elif not st.running:
            with self.app.lock:
                self.app.changed(SCORES)

    def _start(self, event: viser.GuiEvent) -> None:
        client = event.client
        try:
            settings = ga_settings(self.population.value, self.generations.value)
            seed = seed_value(self.seed.value)
        except ValueError as err:
            self.app.notify(client, "Not started", str(err), color="red")
            return
        engine = self.engine.value
        live = cw.ClipLive(engine, settings.generations)
        if not self.app.start_job(
            client,
            SLOT,
            f"GA ({engine}) on the clips with {self.cs.model}",
            lambda job: cw.tune(
                job,
                self.cs,
                engine=engine,
                population=settings.population,
                generations=settings.generations,
                seed=seed,
                live=live,
            ),  # fmt: skip
            lambda job: self._push(job, live, client),
            exclusive_with=(SCORE_SLOT,),
        ):
            return
        self.cs.live = live

    def _push(self, job: jobs.Job, live: cw.ClipLive, client: viser.ClientHandle | None) -> None:
        """Redraw the run from its record (called by the job, throttled; always at the end)."""
        st = job.status
        with self._push_lock, self.app.server.atomic():
            self.view.show(st)
            self.live_md.content = live_line(live)
            if live.rows:
                self.plot.data = thinned(live.series())
                self.plot.visible = True
                gen = live.rows[-1][0]
                with live.lock:
                    w = None if live.best_weights is None else live.best_weights.copy()
                self.bars.content = weight_bars_html(live.prompts, w, gen)
            self.run_btn.disabled = st.running
            self.stop_btn.disabled = not st.running or st.stop_requested
        if st.state == "failed":
            self.app.notify(client, "Tuning failed", st.error or "", color="red")
        if not st.running:
            self.show_ready()
            if job.result is not None:
                with self.app.lock:
                    self.app.changed(RUN)
