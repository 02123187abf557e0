"""The Results and Export tabs of a continuous project.

Results read the latest saved run (what `studio clips eval` prints): OPT / ONE / ALL with their mean fit error on
the opt and the held-out (eval) clips and the held-out halfway error, then each held-out clip's curve under OPT's
weights — the normalised weighted similarity, the fitted sigmoid, the fitted halfway and done times against the
labelled ones (a simulator clip's clip.json carries its `done` too). Export writes the continuous recognizer of a
setting (studio.tuning.clips.export, the file `studio clips export` writes) under <project>/exports/ and the
browser downloads it.
"""

from __future__ import annotations

import html
from pathlib import Path
from typing import Any

import viser

from studio.app import clips_figure as cf
from studio.app import clips_work as cw
from studio.app import jobs
from studio.app.continuous_app import RANDOM_NOTE, RUN, ClipsPanelBase
from studio.app.safe import code
from studio.app.work_ui import JobView

EXPORT_SLOT = "clip-export"
SETTINGS = {
    "OPT (the GA's weights)": "opt",
    "ONE (the best single prompt)": "one",
    "ALL (equal weights)": "all",
}
MAX_FIGURES = 12  # held-out clips drawn (the table lists them all)


def _f(v: Any, fmt: str = ".4f") -> str:
    return "–" if v is None else format(v, fmt)


def results_table(run: dict[str, Any]) -> str:
    rows = []
    for name in ("opt", "one", "all"):
        fit = run["settings"][name]["fit"]
        ev = fit.get("eval", {})
        rows.append(
            f"<tr data-setting='{name}'><td><b>{name.upper()}</b></td><td>{_f(fit['opt']['fit_error'])}</td>"
            f"<td>{_f(ev.get('fit_error'))}</td><td>{_f(fit['opt'].get('halfway_error_s'), '.3f')}</td>"
            f"<td>{_f(ev.get('halfway_error_s'), '.3f')}</td></tr>"
        )
    return (
        "<table class='studio-clip-results' style='width:100%;font-size:12px'><tr><th align=left>setting</th>"
        "<th>fit error (opt)</th><th>fit error (eval)</th><th>halfway error opt (s)</th>"
        "<th>halfway error eval (s)</th></tr>" + "".join(rows) + "</table>"
    )


class ClipsResultsPanel(ClipsPanelBase):
    def build(self) -> None:
        gui = self.gui
        gui.add_markdown(
            "OPT / ONE / ALL on the latest run: the mean fit error of the sigmoid (lower is better) on the clips "
            "tuned on and on the held-out ones, and the error of the fitted halfway time against the labelled one."
        )
        self.summary = gui.add_markdown("")
        self.table = gui.add_html("")
        self.figures: list[Any] = []
        self.figure_folder = gui.add_folder("Held-out clips (OPT's weights)")

    def refresh(self) -> None:
        self.show()

    def changed(self, what: str) -> None:
        if what == RUN:
            self.show()

    def show(self) -> None:
        run = self.cs.run
        if run is None:
            self.summary.content = "No run yet: score the clips and run the GA in the Tuning tab."
            self.table.content = ""
            for fig in self.figures:
                fig.visible = False
            return
        ga = run["ga"]
        self.summary.content = (
            f"Run of {code(run.get('model', ''))}: {run['n_opt']} opt clips, {run['n_eval']} held out · "
            f"{ga['engine']} GA, {ga['generations_run']} generations"
            + (" (stopped early)" if ga.get("stopped") else "")
            + (f"\n\n{RANDOM_NOTE}" if str(run.get("model", "")).startswith("tiny:") else "")
        )
        self.table.content = results_table(run)
        held = list(run.get("curves", {}).get("eval", []))[:MAX_FIGURES]
        with self.figure_folder:
            while len(self.figures) < len(held):
                self.figures.append(
                    self.gui.add_plotly(cf.clip_figure("", [0.0, 1.0], [0.0, 0.0], None), aspect=0.32)
                )
        for i, fig in enumerate(self.figures):
            if i < len(held):
                fig.figure = cf.run_curve_figure(held[i], cw.labelled_done(self.cs, held[i]["name"]))
                fig.visible = True
            else:
                fig.visible = False
        if not held:
            self.summary.content += (
                "\n\nNo held-out clips: give some clips the split `eval` to evaluate on them."
            )


class ClipsExportPanel(ClipsPanelBase):
    def build(self) -> None:
        gui = self.gui
        gui.add_markdown(
            "A continuous recognizer is one JSON file: the model, the prompts and their weights, the levels that "
            "map the weighted similarity to progress in [0, 1] and the events' levels. `Recognizer.load` gives "
            "`progress`; `studio watch` and the ROS nodes publish it and the events."
        )
        self.run_md = gui.add_markdown("")
        self.setting = gui.add_dropdown("Setting", tuple(SETTINGS), initial_value=next(iter(SETTINGS)))
        self.export_btn = gui.add_button("Export and download", icon=viser.Icon.DOWNLOAD, color="green")
        self.view = JobView(gui, unit="steps")
        self.summary = gui.add_html("")
        self.export_btn.on_click(self._start)
        self.setting.on_update(lambda _e: self.show())
        self.last: cw.ClipsExport | None = None

    def refresh(self) -> None:
        self.show()

    def changed(self, what: str) -> None:
        if what == RUN:
            self.show()

    def show(self) -> None:
        setting = SETTINGS[self.setting.value]
        run = self.cs.run
        self.run_md.content = (
            f"Exports from the latest run ({code(cw_run_name(self.cs))})."
            if run is not None
            else "No tuning run yet: OPT and ONE need one; ALL needs none (equal weights over the templates)."
        )
        self.export_btn.disabled = run is None and setting != "all"

    def _start(self, event: viser.GuiEvent) -> None:
        client = event.client
        setting = SETTINGS[self.setting.value]
        self.app.start_job(
            client,
            EXPORT_SLOT,
            f"Exporting {setting.upper()} of {self.cs.model}",
            lambda job: cw.export(job, self.cs, setting),
            lambda job: self._show(job, client),
        )

    def _show(self, job: jobs.Job, client: viser.ClientHandle | None) -> None:
        st = job.status
        self.view.show(st)
        self.export_btn.disabled = st.running
        if st.state == "failed":
            self.app.notify(client, "Export failed", st.error or "", color="red")
        elif st.state == "done" and isinstance(job.result, cw.ClipsExport):
            out: cw.ClipsExport = job.result
            self.last = out
            self.summary.content = (
                "<pre style='white-space: pre-wrap; overflow-wrap: anywhere; font-size: 12px'>"
                f"{html.escape(out.summary)}</pre>"
            )
            if client is not None:
                client.send_file_download(out.file_name, out.text.encode("utf-8"), save_immediately=True)
            self.app.notify(client, f"Exported {out.file_name}", f"downloaded, and kept as {out.path}",
                            color="green", seconds=6)  # fmt: skip
            self.show()


def cw_run_name(cs: cw.ClipsState) -> str:
    from studio.tuning import clips as tc

    return Path(tc.run_path(cs.project.root, cs.model)).name
