"""The Tuning tab: run the GA on D_opt and watch it — per-prompt weight bars and a uPlot curve of best and mean
fitness and of D_opt accuracy per generation — with a Stop button that keeps the best weights found so far.

The GA runs in a job thread and records every generation (studio.app.tuning_live); the view is redrawn from that
record at most a few times a second, always once more at the end, so a `fast` run that finishes in a tenth of a
second shows its whole history at once instead of pretending to animate. Every run is saved as a TuningRun in the
project, exactly as `studio tune` saves it, so `studio eval` and `studio export` see it. The handles live on
the server's GUI, so every browser tab shows the same run.
"""

from __future__ import annotations

import html
import math
import threading
from collections.abc import Sequence

import numpy as np
import viser

from studio.app import actions, jobs, state_keys
from studio.app.model_work import ga_settings, run_ga, seed_value, snapshot
from studio.app.safe import code, esc
from studio.app.scoring_panel import SLOT as SCORES_SLOT
from studio.app.scoring_panel import TUNING_SLOT as SLOT
from studio.app.server import Panel
from studio.app.tuning_live import LiveRun, thinned
from studio.app.work_ui import WORK_MODEL, JobView, ModelChoice
from studio.tuning.ga import ENGINES, GASettings

RUN = "run"  # the `what` of app.changed when a run was saved
#: the VQA score choice (`studio tune --vqa-score`): label shown → the value the run and the recognizer record
VQA_SCORE_CHOICES = {"answers (paper)": "answers", "P(yes)": "p_yes"}
EVAL_NOTE = "D_eval accuracy is shown for information only — not for deciding when to stop (that would tune on D_eval)"

SERIES = (
    viser.uplot.Series(label="generation"),
    viser.uplot.Series(label="best E", stroke="#1c64c8", width=2, scale="E"),
    viser.uplot.Series(label="mean E", stroke="#8fb3e6", width=1, scale="E"),
    viser.uplot.Series(label="D_opt accuracy %", stroke="#2e9e54", width=2, scale="%"),
    viser.uplot.Series(
        label="D_eval accuracy % (not for stopping)", stroke="#c93c3c", width=1, dash=(6, 4), scale="%"
    ),
)
SCALES = {
    "x": viser.uplot.Scale(time=False, auto=True),
    "E": viser.uplot.Scale(auto=True),
    "%": viser.uplot.Scale(auto=False, range=(0.0, 100.0)),
}
AXES = (
    viser.uplot.Axis(label="generation"),
    viser.uplot.Axis(scale="E", label="fitness E"),
    viser.uplot.Axis(scale="%", side=1, label="accuracy %", grid=viser.uplot.Axis_Grid(show=False)),
)


def plotted(series: tuple[np.ndarray, ...]) -> tuple[tuple[np.ndarray, ...], dict]:
    """(data, scales) for the chart: the x-axis spans the generations run (a run that converges in five shows
    five, not a line at x = 0), and a run of one row is drawn as a short flat line (uPlot needs an extent). A long
    run is thinned to PLOT_POINTS rows, its last generation kept."""
    series = thinned(series)
    x = series[0]
    if len(x) == 1:
        series = (np.r_[x, x + 1], *(np.r_[v, v] for v in series[1:]))
        x = series[0]
    top = float(x[-1]) if len(x) else 1.0
    scales = {**SCALES, "x": viser.uplot.Scale(time=False, auto=False, range=(0.0, max(1.0, top)))}
    return series, scales


def empty_series() -> tuple[np.ndarray, ...]:
    """Two points of nothing, for a hidden chart: viser's uPlot keeps its x-range relative to the data's extent,
    and an empty first data set (no extent) leaves that range NaN for good, so nothing is ever drawn."""
    return (np.array([0.0, 1.0]), *(np.zeros(2) for _ in SERIES[1:]))


def weight_bars_html(
    prompts: Sequence, weights: np.ndarray | None, generation: int, states: Sequence[str] | None = None
) -> str:
    """One bar per prompt (polarity, text, weight), in prompt order. The weights also ride on a data attribute
    (in prompt order), so what a browser shows can be checked exactly. `states` (a project of K > 2 states): the
    bars grouped under each state's name in its colour, a group's total beside it."""
    if weights is None or not len(prompts):
        return "<div class='studio-weights' data-generation='-1'><small>No run yet.</small></div>"
    rows = []
    order = list(range(len(prompts)))
    if states:
        order.sort(key=lambda i: (prompts[i].state, i))
        w_all = np.asarray(weights, dtype=np.float64)
    for pos, i in enumerate(order):
        p, w = prompts[i], weights[i]
        sign, colour = ("+", "#2e9e54") if p.polarity > 0 else ("−", "#c93c3c")
        if states:
            k = int(p.state)
            sign, colour = str(k + 1), state_keys.STATE_CSS[k % len(state_keys.STATE_CSS)]
            if pos == 0 or prompts[order[pos - 1]].state != p.state:
                total = float(sum(w_all[j] for j in order if prompts[j].state == p.state))
                name = html.escape(states[k] if k < len(states) else f"state {k + 1}")
                rows.append(
                    f"<div class='studio-state-group' data-state='{k}' style='margin:6px 0 2px;font-weight:bold;"
                    f"color:{colour}'>{name} <small style='color:#666'>(weights sum {total:.3f})</small></div>"
                )
        text = html.escape(p.text)
        rows.append(
            "<div style='display:flex;align-items:center;gap:6px;margin:1px 0' "
            f"title='{text} (weight {w:.4f})'>"
            f"<span style='width:12px;color:{colour};font-weight:bold'>{sign}</span>"
            "<span style='flex:0 0 52%;overflow:hidden;white-space:nowrap;text-overflow:ellipsis'>"
            f"{text}</span>"
            "<span style='flex:1;height:10px;background:#e8e8e8;position:relative'>"
            f"<span class='studio-bar' style='position:absolute;left:0;top:0;bottom:0;width:{100 * w:.1f}%;"
            f"background:{colour}'></span></span>"
            f"<span style='width:42px;text-align:right;font-variant-numeric:tabular-nums'>{w:.3f}</span></div>"
        )
    data = ",".join(f"{w:.6f}" for w in weights)
    return (
        f"<div class='studio-weights' data-generation='{generation}' data-weights='{data}' "
        f"style='font-size:12px'>{''.join(rows)}</div>"
    )


def _pct(v: float) -> str:
    return "–" if not math.isfinite(v) else f"{100 * v:.0f}%"


def live_line(live: LiveRun | None) -> str:
    if live is None:
        return ""
    last = live.last()
    if last is None:
        return ""
    gen, best, mean, acc_opt, acc_eval = last
    text = (
        f"generation **{gen}** / {live.generations} · best E **{best:.4f}** · mean E {mean:.4f} · "
        f"D_opt accuracy **{_pct(acc_opt)}** · D_eval accuracy {_pct(acc_eval)} <small>(not for deciding when "
        f"to stop)</small>"
    )
    if live.vqa_score == "p_yes":
        text += " · tuned on **P(yes)**"
    if live.run_path is not None:
        how = "stopped early: the best weights so far are kept and" if live.stopped else "finished and"
        text += f"\n\nRun {how} saved as {code(live.run_path)} (what `studio eval` and `studio export` use)."
        if live.final_e is not None:
            text += f" E on D_opt of the saved weights, in float64: {live.final_e:.4f}."
    if live.random_weights:
        text += "\n\n⚠ random weights (a tiny test model): these figures mean nothing."
    return text


class TuningPanel(Panel):
    def build(self) -> None:
        gui = self.gui
        gui.add_markdown(
            "The GA tunes one weight per prompt on D_opt (the paper's §2.3: population 300, 1000 generations). "
            "`fast` runs the same operators on a NumPy population in a fraction of a second; `deap` is the "
            "reference, DEAP's own loop. Each run is saved in the project's `runs/`, as `studio tune` does."
        )
        self.model = ModelChoice(self)
        d = GASettings()
        self.engine = gui.add_dropdown("Engine", ENGINES, initial_value="fast")
        self.vqa_score = gui.add_dropdown(
            "VQA score",
            tuple(VQA_SCORE_CHOICES),
            initial_value="answers (paper)",
            hint="answers: the share of valid yes/no answers (the paper's). P(yes): the probability of yes at "
            "the first token, continuous and free of sampling noise. Recorded in the run and its export.",
            visible=False,
        )
        self.population = gui.add_number("Population", initial_value=d.population, min=2, step=1)
        self.generations = gui.add_number("Generations", initial_value=d.generations, min=0, step=1)
        self.seed = gui.add_number("Seed", initial_value=0, min=0, step=1)
        self.run_btn = gui.add_button("Run the GA", icon=viser.Icon.PLAYER_PLAY, color="green")
        self.stop_btn = gui.add_button(
            "Stop (keep the best so far)", icon=viser.Icon.PLAYER_STOP, color="red", disabled=True
        )
        self.ready_md = gui.add_markdown("")
        self.view = JobView(gui, unit="generations")
        self.live_md = gui.add_markdown("")
        self.plot = gui.add_uplot(
            empty_series(),
            SERIES,
            title="Fitness and accuracy per generation",
            scales=SCALES,
            axes=AXES,
            aspect=2.4,
            visible=False,
        )
        gui.add_markdown(f"<small>{EVAL_NOTE}.</small>")
        with gui.add_folder("Best weights so far (one bar per prompt)"):
            self.bars = gui.add_html(weight_bars_html([], None, -1))
        self._push_lock = threading.Lock()
        self.run_btn.on_click(self._start)
        self.stop_btn.on_click(lambda _e: self.app.state.jobs.stop(SLOT))

    def refresh(self) -> None:
        p = self.app.state.project
        if p is None:
            return
        self.model.show()
        self._show_vqa_choice()
        self.show_ready()
        if not self.app.state.jobs.running(SLOT):
            self.seed.value = int((p.settings or {}).get("seed", 0))
        live = self.app.state.live
        if live is None or live.project_root != p.root:
            with self._push_lock:
                self.plot.visible = False
                self.plot.data = empty_series()
                self.bars.content = weight_bars_html([], None, -1)
                self.live_md.content = ""

    def changed(self, what: str) -> None:
        if what in ("images", "labels", "prompts", "states", WORK_MODEL, "model"):
            self.show_ready()
        if what in (WORK_MODEL, "model"):
            self.model.show()
            self._show_vqa_choice()

    def _work_kind(self) -> str | None:
        """The chosen model's kind, "itr" or "vqa", from its spec alone (nothing is loaded); None if unknown."""
        from studio.models import SpecError, parse_spec

        try:
            return parse_spec(actions.work_model(self.app.state)).kind
        except SpecError:
            return None

    def show_ready(self) -> None:
        """Disable Run while the GA has nothing to tune on (no images, no prompts, a state with no label), and say
        why."""
        from studio.app.work_ui import not_ready

        if self.app.state.jobs.running(SLOT):
            return
        why = not_ready(self.app.state.project, self._work_kind(), labelled=True)
        self.run_btn.disabled = why is not None
        self.ready_md.content = f"<small>Nothing to tune yet: {esc(why)}.</small>" if why else ""

    def _show_vqa_choice(self) -> None:
        """The VQA score choice only means something for a VQA model: an ITR project never sees it."""
        if self.app.state.project is not None:
            self.vqa_score.visible = self._work_kind() == "vqa"

    def _start(self, event: viser.GuiEvent) -> None:
        client = event.client
        with self.app.lock:
            state = self.app.state
            if state.project is None:
                self.app.notify(client, "Not done", "no project is open", color="red")
                return
            try:
                settings = ga_settings(self.population.value, self.generations.value)
                seed = seed_value(self.seed.value)
            except ValueError as err:
                self.app.notify(client, "Not started", str(err), color="red")
                return
            engine = self.engine.value
            project, spec = snapshot(state.project), actions.work_model(state)
            vqa_score = VQA_SCORE_CHOICES[self.vqa_score.value] if self._work_kind() == "vqa" else "answers"
            live = LiveRun(project.root, spec, engine, seed, settings.population, settings.generations)
            if not self.app.start_job(
                client,
                SLOT,
                f"GA ({engine}) with {spec}",
                lambda job: run_ga(
                    job,
                    project,
                    spec,
                    engine=engine,
                    settings=settings,
                    seed=seed,
                    live=live,
                    vqa_score=vqa_score,
                ),
                lambda job: self._push(job, live, client),
                exclusive_with=(SCORES_SLOT,),
            ):
                return
            state.live = live

    def _push(self, job: jobs.Job, live: LiveRun, client: viser.ClientHandle | None) -> None:
        """Redraw the run from its record (called by the job, throttled; always at the end)."""
        st = job.status
        with self._push_lock, self.app.server.atomic():
            self.view.show(st)
            self.live_md.content = live_line(live)
            if live.rows:
                self.plot.data, self.plot.scales = plotted(live.series())
                self.plot.visible = True
                project = self.app.state.project
                k_states = project.states if project is not None and project.more_states else None
                self.bars.content = weight_bars_html(live.prompts, live.weights(), live.generation, k_states)
            self.run_btn.disabled = st.running
            self.stop_btn.disabled = not st.running or st.stop_requested
            if not st.running:
                self.show_ready()
        if st.state == "failed":
            self.app.notify(client, "Tuning failed", st.error or "", color="red")
        elif not st.running and job.result is not None:
            with self.app.lock:
                self.app.changed(RUN)
