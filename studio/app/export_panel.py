"""The Export tab: the recognizer JSON a robot loads (studio.runtime), from the run of the chosen model picked here
(studio.app.run_picker: the best finished run unless another is chosen), in the setting chosen here — downloaded by
the browser and kept under <project>/exports/ (written atomically). The summary names the run it came from.

It is `studio export`'s path (studio.recognizer.export_project), so the file is the one the CLI would write, and it
predicts what the Results table reports: the same weights, through the same decision rule.
"""

from __future__ import annotations

import html
from pathlib import Path
from typing import Any

import viser

from studio.app import actions, jobs
from studio.app import run_picker as rp
from studio.app.model_work import EXPORTS_DIR, Export, export, refuse_download, snapshot
from studio.app.safe import code
from studio.app.server import Panel
from studio.app.tuning_panel import RUN
from studio.app.work_ui import WORK_MODEL, JobView
from studio.tuning.ga import ONE_MEANS

SLOT = "export"
NO_RUN = "(no tuning run yet)"
#: The export summary, wrapped to the panel's width (a code block cut it at the right).
SUMMARY_HTML = (
    "<pre style='white-space: pre-wrap; overflow-wrap: anywhere; font-size: 12px; margin: 0; padding: 8px; "
    "background: #f5f5f5; border-radius: 4px'>{}</pre>"
)
CHOICES = {
    "OPT (the GA's weights)": "opt",
    f"ONE ({ONE_MEANS})": "one",
    "ALL (equal weights)": "all",
}


class ExportPanel(Panel):
    def build(self) -> None:
        gui = self.gui
        gui.add_markdown(
            "A recognizer is one JSON file: the model, the prompts and their weights, the decision rule. A robot "
            "loads it with `studio.runtime` (no studio, no viser needed). The paper's robot used ALL."
        )
        self.run_md = gui.add_markdown("")
        self.run_pick = gui.add_dropdown(
            "Run",
            (NO_RUN,),
            initial_value=NO_RUN,
            hint="date · engine · generations · finished or stopped · "
            "D_opt and D_eval accuracy in the setting below; the best finished run unless you choose another",
        )
        self.choices: dict[str, rp.RunChoice] = {}
        self.chosen: Path | None = None  # a run picked by hand (kept while it exists); None: the default
        self._showing = False
        self.setting = gui.add_dropdown("Setting", tuple(CHOICES), initial_value=next(iter(CHOICES)))
        self.onnx = gui.add_checkbox(
            "Also ONNX",
            initial_value=False,
            hint="the ITR image tower as an .onnx file beside the JSON: the robot then predicts with onnxruntime, "
            "no torch (studio export --onnx)",
        )
        self.export_btn = gui.add_button("Export and download", icon=viser.Icon.DOWNLOAD, color="green")
        self.view = JobView(gui, unit="steps")
        self.summary = gui.add_html("")
        self.files = gui.add_markdown("")
        self.export_btn.on_click(self._start)
        self.shipped_btn = gui.add_button(
            "Make ALL recognizers of the robot's refrigerator, cabinet and room door"
        )
        self.shipped_btn.on_click(self._shipped)
        self.setting.on_update(lambda _: self._show_run())  # ALL can be exported without a run
        self.run_pick.on_update(self._picked)

    def _picked(self, _event) -> None:
        if self._showing:  # our own update of the options
            return
        choice = self.choices.get(self.run_pick.value)
        self.chosen = choice.path if choice is not None else None
        self._show_run()

    def chosen_run(self) -> rp.RunChoice | None:
        """The run an export now takes."""
        return self.choices.get(self.run_pick.value)

    def _shipped(self, event) -> None:
        """The shipped projects' ALL recognizers of the chosen model, into this project's exports/ (the Robot tab
        lists them)."""
        from studio.app.shipped import export_shipped_all

        with self.app.lock:
            if self.app.state.project is None:
                return
            spec, dest = actions.work_model(self.app.state), self.app.state.project.root / "exports"
        paths = self.app.prepare(event.client, _shipped_here, export_shipped_all, spec, dest)
        if not paths:
            return
        self._robot_follows()
        self.app.notify(
            event.client,
            f"Made {len(paths)} ALL recognizers",
            ", ".join(p.name for p in paths) + f" in {dest} (the Robot tab lists them)",
            color="green",
        )

    def _robot_follows(self) -> None:
        """The Robot tab lists exports/ files: show it the new ones without a Rescan press."""
        rescan = getattr(self.app.robot, "rescan", None)
        if rescan is not None:
            try:
                rescan()
            except Exception as err:  # the Robot tab's trouble must not turn an export into a failure
                print(f"Robot tab rescan after an export failed: {type(err).__name__}: {err}")

    def refresh(self) -> None:
        self.summary.content = ""
        self._show_run()

    def changed(self, what: str) -> None:
        if what in (RUN, WORK_MODEL, "model"):
            self._show_run()

    def _show_run(self) -> None:
        p = self.app.state.project
        if p is None:
            return
        spec = actions.work_model(self.app.state)
        setting = CHOICES.get(self.setting.value) or "opt"
        choices = rp.run_choices(p, spec, setting)
        self.choices = {c.label: c for c in choices}
        by_path = {c.path: c for c in choices}
        best = rp.best(choices, setting)
        pick = by_path.get(self.chosen) if self.chosen is not None else None
        if pick is None:
            self.chosen = None
        pick = pick or best
        self._showing = True
        try:
            self.run_pick.options = [c.label for c in choices] or [NO_RUN]
            self.run_pick.value = pick.label if pick is not None else NO_RUN
        finally:
            self._showing = False
        self.run_pick.disabled = not choices
        if pick is None:
            self.run_md.content = (
                f"No tuning run of {code(spec)} yet: OPT and ONE need one (run the GA in the Tuning tab). "
                "ALL needs none — equal weights over the templates, no images, as the paper's robot ran."
            )
        else:
            why = (
                "the run you chose"
                if self.chosen is not None
                else ("the best finished run" if not pick.run.stopped else "the latest run (none finished)")
            )
            self.run_md.content = f"Exports {why} of {code(spec)}, {code(pick.path.name)} — {len(choices)} run(s) to choose from."
        self.export_btn.disabled = pick is None and setting != "all"
        folder = p.root / EXPORTS_DIR
        found = sorted([*folder.glob("*.json"), *folder.glob("*.onnx")]) if folder.is_dir() else []
        self.files.content = (
            f"<small>Kept in {code(folder)}: " + ", ".join(code(f.name) for f in found) + "</small>"
            if found
            else ""
        )

    def _start(self, event: viser.GuiEvent) -> None:
        client = event.client
        setting = CHOICES.get(self.setting.value)
        with self.app.lock:
            state = self.app.state
            if state.project is None or setting is None:
                self.app.notify(client, "Not done", "no project is open", color="red")
                return
            project, spec = snapshot(state.project), actions.work_model(state)
            onnx = bool(self.onnx.value)
            choice = self.chosen_run()
            run_path = choice.path if choice is not None else None
            self.app.start_job(
                client,
                SLOT,
                f"Exporting {setting.upper()} of {spec}" + (" with its ONNX image tower" if onnx else ""),
                lambda job: export(job, project, spec, setting, onnx, run_path),
                lambda job: self._show(job, client),
            )

    def _show(self, job: jobs.Job, client: viser.ClientHandle | None) -> None:
        st = job.status
        self.view.show(st)
        self.export_btn.disabled = st.running
        if st.state == "failed":
            self.app.notify(client, "Export failed", st.error or "", color="red")
            self._show_run()
        elif st.state == "done" and isinstance(job.result, Export):
            out: Export = job.result
            self.summary.content = SUMMARY_HTML.format(html.escape(out.summary + run_line(out)))
            if client is not None:
                client.send_file_download(out.file_name, out.text.encode("utf-8"), save_immediately=True)
                if out.onnx_path is not None:
                    client.send_file_download(
                        out.onnx_path.name, out.onnx_path.read_bytes(), save_immediately=True
                    )
            self._robot_follows()
            self.app.update_header()  # the first steps: Export done
            tower = (
                f"\nand its image tower {out.onnx_path.name} beside it (onnxruntime, no torch)"
                if out.onnx_path
                else ""
            )
            self.app.notify(
                client,
                f"Exported {out.file_name}",
                f"downloaded, and kept as {out.path}{tower}",
                color="green",
                seconds=6,
            )
            self._show_run()


def run_line(out: Export) -> str:
    """The summary's last line: the tuning run the recognizer came from, as its model card records it."""
    import json

    tuning = json.loads(out.text)["model_card"].get("tuning") or {}
    if not tuning.get("run_file"):
        return "\n  from no tuning run (ALL from the templates)"
    state = "stopped early" if tuning.get("stopped_early") else "finished"
    return (
        f"\n  from run {tuning['run_file']} ({tuning.get('created', '')}, "
        f"{tuning.get('generations_run', 0)} generations, {state})"
    )


def _shipped_here(make: Any, spec: str, dest: Path) -> Any:
    """`make(spec, dest)` when the model's weights are here: a button's callback never starts a silent download
    (ValueError: Score fetches them, with progress, where the hub is reachable)."""
    refuse_download(spec)
    return make(spec, dest)
